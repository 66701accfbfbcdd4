"""Main-lobe check of a node's monopulse angle: is the echo inside the beam's main lobe?

The phase-comparison monopulse (crn_hil.rf.antenna) measures psi, the phase of half 1
against half 0, and reads the offset sine u = psi lambda / (pi D). psi is known only modulo
2 pi, so u is known only modulo 2 lambda / D: a target in a sidelobe (|D u / lambda| > 1)
gives the angle of a main-lobe image, wrong by whole multiples of 2 lambda / D (12.8
degrees at 30 dB), with the small sigma of a strong echo. The two halves cannot tell the
lobes apart by themselves: both have the same pattern sinc(D u / (2 lambda)), so their
amplitude ratio is 1 everywhere and the sum / difference ratio |Delta / Sigma| =
|tan(psi / 2)| is a function of the wrapped psi, exactly as ambiguous as the phase.

What does tell the lobes apart is the echo's strength. The target's radar cross section is
the scenario's (isotropic, frequency-flat) and the radar equation is public (the nodes use
it to know which misses to expect, crn_hil.rf.footprint), so from the measured range a node
knows the echo power P_y the beam's axis would give, and the power it measured on the sum
beam over P_y is the two-way beam gain g towards the target (sinc^4 of the offset; on
default-scenario detections it matches the emulator's true gain within about 1 dB). No
sidelobe gives more than ``SIDELOBE_PEAK`` (the first sidelobe, -26.5 dB two-way), so:

* g >= ``MARGIN`` x ``SIDELOBE_PEAK`` (-20.5 dB; the 6 dB margin covers the power
  estimate's scatter): the echo is in the main lobe and the angle stands with its
  Cramer-Rao sigma. A node that tracks keeps the target within half its 3 dB beamwidth
  (g >= -6 dB), so this costs a tracking node nothing;
* weaker: every u_k = u + k 2 lambda / D (k integer, |u_k| <= 1: the face receives only
  from the front) whose pattern could have given the measured echo (``MARGIN`` x
  sinc^4(D u_k / lambda) >= g) is a possible direction. The reported sine stays the
  measured one and its sigma becomes the distance to the farthest possible direction (in
  quadrature with the Cramer-Rao sigma), so every candidate lies within one sigma.

Why widen the sigma rather than drop the detection: a sidelobe echo's delay and Doppler are
as good as a main-lobe echo's (at 190 m the range error is millimetres), and the node's
track and the CC can use its range and radial velocity; only the angle is unknown, and an
angle sigma of a large part of the sine range says just that. What this assumes: the
target's RCS is the scenario's. A target 20 dB stronger than assumed could pass a sidelobe
echo as main-lobe; a guard channel (an auxiliary wide-beam receiver) is the hardware test
that needs no RCS.
"""

from __future__ import annotations

import math

import numpy as np

from crn_hil.rf.antenna import aperture_m
from crn_hil.rf.radar_equation import echo_power_w
from crn_hil.scenario import Scenario


def sidelobe_peak() -> float:
    """Largest two-way power gain sinc^4(x) outside the main lobe (|x| >= 1): the first
    sidelobe, 2.2e-3 (-26.5 dB) at x = 1.43 (a fine grid over the first sidelobe)."""
    x = np.linspace(1.0, 2.0, 20001)
    return float(np.max(np.sinc(x) ** 4))


SIDELOBE_PEAK = sidelobe_peak()
MARGIN = 10 ** (6.0 / 10)  # power: the scatter a measured beam gain is allowed


class MainLobe:
    """The main-lobe check of a scenario's nodes (every node has the same antenna)."""

    def __init__(self, scenario: Scenario):
        lams = [scenario.wavelength_m(n) for n in range(scenario.channels.count)]
        #: per channel: P_y r^4 of an echo on the beam's axis (W m^4)
        self.echo_w_at_1m = [float(echo_power_w(scenario, 1.0, lam)) for lam in lams]
        #: per channel: D / lambda, the pattern's x per unit of offset sine
        self.x_per_u = [aperture_m(scenario) / lam for lam in lams]

    def beam_gain(self, echo_w: float, range_m: float, channel: int) -> float:
        """Two-way beam gain g the echo measured at ``range_m`` implies: its per-sample
        power on the sum beam ``echo_w`` (W) over the radar equation's on the axis."""
        return echo_w * max(range_m, 1.0) ** 4 / self.echo_w_at_1m[channel]

    def candidates(self, sin_angle: float, gain: float, channel: int) -> list[float]:
        """Offset sines the measured ``sin_angle`` and beam ``gain`` can come from: the
        monopulse images u + k 2 lambda / D in [-1, 1] whose pattern could give ``gain``."""
        xu = self.x_per_u[channel]
        period = 2.0 / xu
        k_lo, k_hi = math.ceil((-1.0 - sin_angle) / period), math.floor((1.0 - sin_angle) / period)
        us = [sin_angle + k * period for k in range(k_lo, k_hi + 1)]
        return [u for u in us if MARGIN * float(np.sinc(xu * u)) ** 4 >= gain]

    def sin_sigma(
        self, sin_angle: float, crb_sigma: float, echo_w: float, range_m: float, channel: int
    ) -> float:
        """The reported sigma of ``sin_angle``: ``crb_sigma`` for an echo in the main lobe,
        widened to cover every possible direction otherwise (module docstring)."""
        gain = self.beam_gain(echo_w, range_m, channel)
        if gain >= MARGIN * SIDELOBE_PEAK:
            return crb_sigma
        us = self.candidates(sin_angle, gain, channel)
        spread = max((abs(u - sin_angle) for u in us), default=0.0)
        return math.hypot(crb_sigma, spread)
