"""The main-lobe check (crn_hil.dsp.main_lobe): a sidelobe echo's ambiguous monopulse angle
is reported with a sigma that covers it; a main-lobe echo keeps its Cramer-Rao sigma."""

import math

import numpy as np
import pytest

from crn_hil.dsp.main_lobe import MARGIN, SIDELOBE_PEAK, MainLobe
from crn_hil.dsp.node_processing import NodeProcessor
from crn_hil.rf import antenna
from crn_hil.rf.emulator import Emulator
from crn_hil.rf.footprint import Footprint
from crn_hil.rf.geometry import make_geometry
from crn_hil.rf.interference import SynthesizedInterference
from crn_hil.rf.radar_equation import echo_power_w, sin_angle_crb
from crn_hil.scenario import scenario_from_dict


def test_sidelobe_peak_is_the_first_sidelobe_of_sinc4():
    assert 10 * math.log10(SIDELOBE_PEAK) == pytest.approx(-26.52, abs=0.01)
    x = np.linspace(1.0, 20.0, 200001)  # no later sidelobe is higher
    assert np.max(np.sinc(x) ** 4) == pytest.approx(SIDELOBE_PEAK, rel=1e-6)


def test_beam_gain_inverts_the_radar_equation(quick):
    lobe = MainLobe(quick)
    lam = quick.wavelength_m(3)
    echo_w = float(echo_power_w(quick, 2500.0, lam)) * 0.37
    assert lobe.beam_gain(echo_w, 2500.0, 3) == pytest.approx(0.37, rel=1e-12)


def test_main_lobe_echo_keeps_its_sigma(quick):
    lobe = MainLobe(quick)
    lam = quick.wavelength_m(0)
    for g in (1.0, 0.25, 1.01 * MARGIN * SIDELOBE_PEAK):
        echo_w = float(echo_power_w(quick, 4000.0, lam)) * g
        assert lobe.sin_sigma(0.01, 2e-3, echo_w, 4000.0, 0) == 2e-3


@pytest.mark.parametrize("x_true", [-1.69, 1.43, 2.4, -3.5])
def test_sidelobe_echo_sigma_covers_the_true_direction(quick, x_true):
    """A target at x = D u / lambda outside the main lobe: the monopulse reads the image
    wrapped into (-1, 1]; with the true two-way gain the sigma reaches the true u."""
    lobe = MainLobe(quick)
    lam = quick.wavelength_m(2)
    xu = antenna.aperture_m(quick) / lam
    x_meas = (x_true + 1.0) % 2.0 - 1.0
    u_true, u_meas = x_true / xu, x_meas / xu
    g = float(np.sinc(x_true) ** 4)
    echo_w = float(echo_power_w(quick, 300.0, lam)) * g
    sigma = lobe.sin_sigma(u_meas, 1e-4, echo_w, 300.0, 2)
    assert abs(u_meas - u_true) > 0.2  # the angle is off by whole lobes
    assert sigma >= abs(u_meas - u_true)
    assert any(abs(u - u_true) < 1e-9 for u in lobe.candidates(u_meas, g, 2))


def test_node_processing_reports_a_sidelobe_detection_as_ambiguous():
    """Through the emulator: beams steered so the target sits in the first sidelobe of
    every node (x = +-1.5) at a high SINR; each detection's angle is the wrong image, and
    its sigma reaches the truth (up to the image's own noise, 3 Cramer-Rao sigmas). On the
    target the sigma is the Cramer-Rao one."""
    s = scenario_from_dict({"interference": {"sinr_reference": "per-sample",
                                             "median_sinr_db": 25.0}}, "strong")  # fmt: skip
    geo = make_geometry(s, 3)
    emu = Emulator(s, 3, geo, SynthesizedInterference(s, 3, geo))
    fp, proc = Footprint.of(s), NodeProcessor(s)
    t = 10.5 * s.frame_s
    gates = [fp.gate_start(float(r)) for r in geo.ranges_m(t)]
    on_target = geo.bearings_rad(geo.target_at(t))
    channels = list(range(s.network.nodes))
    lam = np.array([s.wavelength_m(c) for c in channels])
    for e in proc.process_many(emu.step(10, channels, gates, on_target).blocks):
        if e.detected:
            crb = sin_angle_crb(s, 10 ** (e.post_sinr_db / 10), s.wavelength_m(e.channel))
            assert e.sin_angle_sigma == pytest.approx(float(crb), rel=1e-12)
    checked = 0
    for x in (-1.5, 1.5):
        u = x * lam / antenna.aperture_m(s)
        out = emu.step(10, channels, gates, on_target - np.arcsin(u))
        for m, e in enumerate(proc.process_many(out.blocks)):
            if not e.detected or e.collided:
                continue
            checked += 1
            assert abs(e.sin_angle - u[m]) > 0.15  # the wrapped image
            crb = sin_angle_crb(s, 10 ** (e.post_sinr_db / 10), lam[m])
            assert abs(e.sin_angle - u[m]) <= e.sin_angle_sigma + 3 * crb
    assert checked >= 6
