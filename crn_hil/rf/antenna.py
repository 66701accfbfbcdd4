"""A node's antenna: a steered aperture whose size follows from its gain, received on two halves.

The aperture is square, side D, uniformly illuminated, with the scenario's gain at the band
centre: A = D^2 = G lambda^2 / (4 pi) (D = 1.11 m at 30 dB and 2.42 GHz). Uniform
illumination is the one pattern whose gain is exactly 4 pi A / lambda^2 (100 % aperture
efficiency), so the size and the beam follow from the stated gain with nothing else
assumed; a tapered aperture would have lower sidelobes (here -13.3 dB one-way) but need
a larger A for the same gain.

Azimuth cut, with u = sin(theta - pointing) for a target at bearing theta:

* one-way voltage pattern of the whole aperture sinc(D u / lambda) (np.sinc, sin(pi x) /
  (pi x)): 3 dB beamwidth 0.886 lambda / D = 5.7 degrees, first nulls at u = +-lambda / D;
* each half (D / 2 wide) sinc(D u / (2 lambda)); the halves' phase centres are D / 2
  apart, so they see the echo with phases -+psi / 2, psi = pi D u / lambda, and their sum is
  the whole aperture again (sinc(x / 2) cos(pi x / 2) = sinc(x));
* the echo leaves through the whole aperture and returns through the halves: the two-way
  power gain off the pointing direction is sinc^4(D u / lambda) on the sum of the halves;
* phase-comparison monopulse: psi from the two halves gives u = psi lambda / (pi D),
  unambiguous for |psi| < pi, that is within the main lobe.

The array is electronically steered and modelled facing its pointing direction wherever it
points (no scan loss, nothing received from behind the face): an idealised array covering
360 degrees, e.g. several faces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crn_hil.scenario import C_MPS, Scenario


def aperture_m(scenario: Scenario) -> float:
    """Side D of the square aperture whose gain is ``gain_db`` at the band centre:
    A = G lambda^2 / (4 pi), D = sqrt(A)."""
    centre_hz = (scenario.centre_hz(0) + scenario.centre_hz(scenario.channels.count - 1)) / 2
    gain = 10 ** (scenario.radar.gain_db / 10)
    return C_MPS / centre_hz * math.sqrt(gain / (4 * math.pi))


HALF_POWER_X = 0.44295  # sinc^2(x) = 1/2: the 3 dB point of the one-way pattern, x = D u / lambda


def beamwidth_rad(scenario: Scenario) -> float:
    """3 dB beamwidth of the one-way pattern at the band centre: 2 asin(0.443 lambda / D),
    about 0.886 lambda / D (5.7 degrees at 30 dB)."""
    centre_hz = (scenario.centre_hz(0) + scenario.centre_hz(scenario.channels.count - 1)) / 2
    return 2 * math.asin(HALF_POWER_X * C_MPS / centre_hz / aperture_m(scenario))


def monopulse_spacing_m(scenario: Scenario) -> float:
    """Distance between the phase centres of the aperture's two halves (D / 2)."""
    return aperture_m(scenario) / 2.0


def offset_sine(bearing_rad: np.ndarray, pointing_rad: np.ndarray) -> np.ndarray:
    """u = sin(bearing - pointing), the target's direction in the steered beam's frame."""
    return np.sin(np.asarray(bearing_rad) - np.asarray(pointing_rad))


def in_front(bearing_rad: np.ndarray, pointing_rad: np.ndarray) -> np.ndarray:
    """1.0 where the bearing is in front of the steered face, 0.0 behind it."""
    return (np.cos(np.asarray(bearing_rad) - np.asarray(pointing_rad)) > 0).astype(float)


@dataclass(frozen=True)
class Aperture:
    """A scenario's aperture side D and half spacing D / 2 (m), derived once: the pattern
    functions take them from here, so an emulator evaluating them every frame does not
    derive the aperture from the scenario again."""

    side_m: float
    spacing_m: float

    @classmethod
    def of(cls, scenario: Scenario) -> Aperture:
        return cls(aperture_m(scenario), monopulse_spacing_m(scenario))

    def one_way(self, u: np.ndarray, wavelength_m: np.ndarray) -> np.ndarray:
        """Voltage pattern of the whole aperture (1 on the pointing direction)."""
        return np.sinc(self.side_m * np.asarray(u) / np.asarray(wavelength_m))

    def half_one_way(self, u: np.ndarray, wavelength_m: np.ndarray) -> np.ndarray:
        """Voltage pattern of one half of the aperture (amplitude only; see ``half_phase``)."""
        return np.sinc(self.spacing_m * np.asarray(u) / np.asarray(wavelength_m))

    def half_phase(self, u: np.ndarray, wavelength_m: np.ndarray) -> np.ndarray:
        """psi = 2 pi (D / 2) u / lambda: phase of half 1 relative to half 0 (rad)."""
        return 2 * np.pi * self.spacing_m * np.asarray(u) / np.asarray(wavelength_m)


def one_way(scenario: Scenario, u: np.ndarray, wavelength_m: np.ndarray) -> np.ndarray:
    """Voltage pattern of the whole aperture (1 on the pointing direction)."""
    return Aperture.of(scenario).one_way(u, wavelength_m)


def half_one_way(scenario: Scenario, u: np.ndarray, wavelength_m: np.ndarray) -> np.ndarray:
    """Voltage pattern of one half of the aperture (amplitude only; see ``half_phase``)."""
    return Aperture.of(scenario).half_one_way(u, wavelength_m)


def half_phase(scenario: Scenario, u: np.ndarray, wavelength_m: np.ndarray) -> np.ndarray:
    """psi = 2 pi (D / 2) u / lambda: phase of half 1 relative to half 0 (rad)."""
    return Aperture.of(scenario).half_phase(u, wavelength_m)


def two_way_gain(scenario: Scenario, u: np.ndarray, wavelength_m: np.ndarray) -> np.ndarray:
    """Power gain of the echo off the pointing direction, transmit and receive (<= 1)."""
    return one_way(scenario, u, wavelength_m) ** 4


def sine_from_phase(scenario: Scenario, psi: float, wavelength_m: float) -> float:
    """The monopulse estimate u = psi lambda / (2 pi D / 2), clipped to [-1, 1]."""
    u = psi * wavelength_m / (2 * np.pi * monopulse_spacing_m(scenario))
    return float(min(max(u, -1.0), 1.0))
