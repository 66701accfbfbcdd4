"""What one frame of a node covers: its range gate, its beam and the echo it can expect.

A node's receiver keeps ``gate_samples`` G fast-time samples of every PRI, starting at the
gate start it chooses; after pulse compression with the L-sample pulse, G - L + 1 lags are
valid. A gate placed for a range r puts r's echo in the middle of those lags, so the gate
holds ranges within ``hold_m`` = (G - L) / 2 range cells of r (165 m at G = 64, L = 20).
The beam points where the node steers it; its 3 dB beamwidth follows from the antenna's
gain (crn_hil.rf.antenna). From the public radar equation a node also knows what post-
integration SINR an echo from a given range would have in a channel whose interference
plus noise it sensed (passive listening), so it can tell a miss it had to expect from one
that says the target is not where it looked. Used by the nodes to aim
(crn_hil.tracking.local) and by the detection test to place a perfect gate
(crn_hil.dsp.detection_roc).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crn_hil.rf import antenna
from crn_hil.rf.radar_equation import echo_power_w, processing_gain
from crn_hil.scenario import C_MPS, Scenario


@dataclass(frozen=True)
class Footprint:
    """The gate and beam geometry of a scenario's nodes (every node has the same)."""

    sample_rate_hz: float
    gate_samples: int
    pulse_samples: int
    max_gate_start: int  # the gate must fit in one PRI
    range_bin_m: float
    max_range_m: float  # farthest unambiguous range
    beamwidth_rad: float  # 3 dB, one way, at the band centre
    processing_gain: int  # post-integration SINR / per-sample SINR
    echo_w_at_1m: tuple[float, ...]  # per channel: the radar equation's P_y r^4 (W m^4)

    @classmethod
    def of(cls, scenario: Scenario) -> Footprint:
        return cls(
            sample_rate_hz=scenario.sample_rate_hz,
            gate_samples=scenario.radar.gate_samples,
            pulse_samples=scenario.pulse_samples,
            max_gate_start=scenario.pri_samples - scenario.radar.gate_samples,
            range_bin_m=scenario.range_bin_m,
            max_range_m=scenario.max_range_m,
            beamwidth_rad=antenna.beamwidth_rad(scenario),
            processing_gain=processing_gain(scenario),
            echo_w_at_1m=tuple(
                float(echo_power_w(scenario, 1.0, scenario.wavelength_m(n)))
                for n in range(scenario.channels.count)
            ),
        )

    @property
    def span_samples(self) -> int:
        """Matched-filter lags beyond the first: the valid lags are 0..span."""
        return self.gate_samples - self.pulse_samples

    @property
    def hold_m(self) -> float:
        """Half the range interval a gate holds around the range it is placed for."""
        return 0.5 * self.span_samples * self.range_bin_m

    def gate_start(self, range_m: float) -> int:
        """Gate start (fast-time sample) that puts an echo from ``range_m`` mid-way in the
        matched-filter span, clipped to the PRI."""
        start = np.rint(2 * range_m / C_MPS * self.sample_rate_hz - self.span_samples / 2)
        return int(min(max(int(start), 0), self.max_gate_start))

    def expected_post_sinr(self, range_m: float, channel: int, sensed_w: float) -> float:
        """Post-integration SINR of an echo from ``range_m`` on the beam's axis in
        ``channel``, over the interference plus noise ``sensed_w`` (W) heard there."""
        echo_w = self.echo_w_at_1m[channel] / max(range_m, 1.0) ** 4
        return echo_w / max(sensed_w, 1e-300) * self.processing_gain
