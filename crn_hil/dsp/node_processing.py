"""A node's radar signal processing, from its IQ block alone (nothing read from truth).

Matched filter (FFT pulse compression) on both halves of the aperture -> their sum (the
whole aperture's beam) -> Doppler FFT across the dwell -> 2-D cell-averaging CFAR on the sum
beam -> maximum-likelihood refinement of delay and Doppler around the peak -> range, radial
velocity, phase-comparison monopulse angle between the two halves (the sine of the angle
off the beam's pointing direction, crn_hil.rf.antenna), per-sample SINR of the sum beam
(its fitted peak against the measured interference-plus-noise, with the processing gain
removed), collision flag (pulses with outlying energy, or a raised floor), and the power
sensed in every channel.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import scipy.fft as sfft

from crn_hil.dsp.main_lobe import MainLobe
from crn_hil.messages import IQBlock, NodeEstimate
from crn_hil.rf.antenna import sine_from_phase
from crn_hil.rf.radar_equation import (
    SUBARRAYS,
    processing_gain,
    range_crb_m,
    sin_angle_crb,
    velocity_crb_mps,
)
from crn_hil.rf.waveform import fft_freqs, pulse_spectrum
from crn_hil.scenario import C_MPS, Scenario


def ca_cfar_threshold(pfa: float, reference_cells: int) -> float:
    """T with P(X > T * mean of n reference cells) = pfa, X and the n cells independent
    exponential (square-law detected complex Gaussian noise): T = n (pfa^(-1/n) - 1)."""
    n = reference_cells
    return float(n * (pfa ** (-1.0 / n) - 1.0))


def _parabolic(y0: float, y1: float, y2: float) -> float:
    """Vertex offset of the parabola through (-1, y0), (0, y1), (1, y2), in [-0.5, 0.5].

    Applied to log power (a Gaussian fit), it starts Newton within ~0.1 cell (measured)."""
    den = y0 - 2 * y1 + y2
    return 0.0 if den >= 0 else min(max(0.5 * (y0 - y2) / den, -0.5), 0.5)


NEWTON_STEPS = 6  # joint (delay, Doppler) Newton iterations at most
# Stop after a step below this (range samples; Doppler FFT bins). Newton converges
# quadratically here: a step d leaves an error of ~0.05 d^2 (measured on default-scenario
# blocks: 1e-2 -> 4e-6, 6e-3 -> 2e-6), so stopping below 1e-2 cell leaves < 1e-5 cell,
# under 5 % of the Cramer-Rao bound even at 70 dB post-integration SINR (2e-4 cell).
NEWTON_TOL = 1e-2


ENERGY_STEP = 1.0 / 16  # grid (samples) of the in-gate pulse-energy table


@lru_cache(maxsize=8)
def in_gate_energy_table(samples: int, gate: int, nfft: int) -> np.ndarray:
    """E(tau) = sum_{n < gate} |s_tau[n]|^2 on tau = -samples + j * ENERGY_STEP.

    s_tau is the band-limited pulse delayed by tau (the emulator's and the matched filter's
    model, ``nfft``-periodic). Its tails spread beyond the pulse, so a gate cuts part of
    them and E(tau) < samples varies with the fractional delay; the ML delay must maximise
    |c(tau)|^2 / E(tau), or it is biased by up to ~2 cm (measured) at the default cube."""
    taus = -samples + ENERGY_STEP * np.arange(int((gate + samples) / ENERGY_STEP) + 3)
    spec = pulse_spectrum(samples, nfft).astype(np.complex128)
    s = np.fft.ifft(spec * np.exp(-2j * np.pi * np.outer(taus, fft_freqs(nfft))), axis=-1)
    table = np.sum(np.abs(s[:, :gate]) ** 2, axis=-1)
    table.setflags(write=False)
    return table


def _box_sum(integral: np.ndarray, r0: int, r1: int, c0: int, c1: int, shape) -> np.ndarray:
    """Sum over the box rows [i + r0, i + r1), cols [j + c0, j + c1) of each padded map
    (the last two axes of ``integral``)."""
    n, m = shape
    return (
        integral[..., r1 : r1 + n, c1 : c1 + m]
        - integral[..., r0 : r0 + n, c1 : c1 + m]
        - integral[..., r1 : r1 + n, c0 : c0 + m]
        + integral[..., r0 : r0 + n, c0 : c0 + m]
    )


def _taylor_peak(dt: float, df: float, rd: list) -> tuple[complex, complex]:
    """Each subarray's peak at the last Newton step's (dt, df) from its value and
    derivatives ``rd`` at the point the step started (second-order Taylor)."""
    r0, r1 = (
        a + b * dt + c * df + 0.5 * d * dt * dt + 0.5 * e * df * df + g * dt * df
        for a, b, c, d, e, g in rd
    )
    return r0, r1


ECHO_RESIDUAL = 1e-3  # echo-power fraction the echo fit may leave in the noise estimate


class NodeProcessor:
    """Per-frame processing of IQ blocks (of any node: it depends only on the scenario);
    stateless apart from cached constants and work buffers."""

    def __init__(self, scenario: Scenario):
        self.s = scenario
        r, det = scenario.radar, scenario.detection
        self.P, self.G, self.L = r.dwell_pulses, r.gate_samples, scenario.pulse_samples
        self.nr = int(2 ** np.ceil(np.log2(self.G + self.L)))
        self.nd = 2 * self.P
        self.valid = self.G - self.L + 1
        self.spec_conj = np.conj(pulse_spectrum(self.L, self.nr))
        self.freqs = fft_freqs(self.nr)
        self.gain = processing_gain(scenario)
        self.lobe = MainLobe(scenario)
        self.coll_ratio = 10 ** (det.collision_ratio_db / 10)
        gd, ref = det.guard_cells, det.reference_cells
        # CFAR boxes, half-sizes (Doppler, range): outer minus guard box
        self.half_outer = (gd + ref // 2, gd + ref)
        self.half_inner = (gd, gd)
        self.n_ref = (2 * self.half_outer[0] + 1) * (2 * self.half_outer[1] + 1) - (2 * gd + 1) ** 2
        #: a cell is detected where its power exceeds threshold x its CFAR noise mean
        self.threshold = ca_cfar_threshold(det.pfa, self.n_ref)
        hd, hr = self.half_outer
        # padding as scipy.ndimage modes: Doppler wraps, range reflects (d c b a | a b c d)
        rows = np.pad(np.arange(self.nd), hd, mode="wrap")
        cols = np.pad(np.arange(self.valid), hr, mode="symmetric")
        self._pad_index = (rows[:, None] * self.valid + cols[None, :]).ravel()
        self._pad_shape = (len(rows), len(cols))
        # Newton derivative factors: d/dtau -> 2j pi f_k, d/df -> -2j pi p
        self._pad_rows, self._pad_cols = rows, cols
        self._energy = in_gate_energy_table(self.L, self.G, self.nr).tolist()
        self._bufs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        a = 2j * np.pi * self.freqs
        self._a_pows = np.stack([np.ones_like(a), a, a * a]).astype(np.complex64)  # (3, nr)
        b = -2j * np.pi * np.arange(self.P)
        self._b_pows = np.stack([np.ones_like(b), b, b * b]).astype(np.complex64)  # (3, P)
        self._j2pi_freqs = (2j * np.pi * self.freqs).astype(np.complex64)
        self._mj2pi_pulses = (-2j * np.pi * np.arange(self.P)).astype(np.complex64)

    def _cfar(self, pmaps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local noise mean of every cell of every map (k, nd, valid) (outer box minus guard
        box) and the detections. Summed-area tables over the padded maps (Doppler wraps,
        range reflects), float64; each map's own axes only, so a map's answer does not
        depend on the others."""
        hd, hr = self.half_outer
        gd, gr = self.half_inner
        k = len(pmaps)
        rows, cols = self._pad_shape
        integral = np.zeros((k, rows + 1, cols + 1))
        padded = pmaps.reshape(k, -1).take(self._pad_index, axis=1).reshape(k, rows, cols)
        np.cumsum(padded, axis=1, out=integral[:, 1:, 1:])
        np.cumsum(integral[:, 1:, 1:], axis=2, out=integral[:, 1:, 1:])
        shape = pmaps.shape[1:]
        outer = _box_sum(integral, 0, 2 * hd + 1, 0, 2 * hr + 1, shape)
        inner = _box_sum(integral, hd - gd, hd + gd + 1, hr - gr, hr + gr + 1, shape)
        mu = (outer - inner) / self.n_ref
        return mu, pmaps > self.threshold * mu

    def _cell_mu(self, pmap: np.ndarray, kd: int, lag: int) -> float:
        """The CFAR noise mean of one cell (same boxes and padding as ``_cfar``)."""
        hd, hr = self.half_outer
        gd, gr = self.half_inner
        rows, cols = self._pad_rows, self._pad_cols
        outer = pmap[rows[kd : kd + 2 * hd + 1]][:, cols[lag : lag + 2 * hr + 1]].sum()
        ri = rows[kd + hd - gd : kd + hd + gd + 1]
        inner = pmap[ri][:, cols[lag + hr - gr : lag + hr + gr + 1]].sum()
        return float(outer - inner) / self.n_ref

    def _detect_many(self, pmaps: np.ndarray) -> list[tuple[int, int] | None]:
        """Strongest CFAR detection (Doppler bin, lag) of every map (n, nd, valid), or None.

        Same answer as ``argmax(where(hits, pmap, -1))`` on each map's full CFAR: if the
        strongest cell passes its own CFAR test it is the strongest detection, so the full
        CFAR maps are computed (in one call) only for the maps where it does not."""
        out: list[tuple[int, int] | None] = []
        pending = []
        for i, flat in enumerate(pmaps.reshape(len(pmaps), -1).argmax(axis=1).tolist()):
            kd, lag = divmod(flat, self.valid)
            if pmaps[i, kd, lag] > self.threshold * self._cell_mu(pmaps[i], kd, lag):
                out.append((kd, lag))
            else:
                out.append(None)
                pending.append(i)
        if pending:
            sub = pmaps[pending]
            _, hits = self._cfar(sub)
            best = np.where(hits, sub, -1.0).reshape(len(pending), -1).argmax(axis=1).tolist()
            for j, i in enumerate(pending):
                if hits[j].any():
                    out[i] = divmod(best[j], self.valid)
        return out

    def _gate_energy(self, tau: float) -> tuple[float, float, float]:
        """E, dE/dtau, d2E/dtau2 of the in-gate pulse energy (local parabola on the table)."""
        table, h = self._energy, ENERGY_STEP
        j = min(max(round((tau + self.L) / h), 1), len(table) - 2)
        u = (tau + self.L) / h - j
        e_m, e_0, e_p = table[j - 1], table[j], table[j + 1]
        a, b = 0.5 * (e_p - e_m), 0.5 * (e_p - 2 * e_0 + e_m)
        return e_0 + a * u + b * u * u, (a + 2 * b * u) / h, 2 * b / (h * h)

    def _refine_many(
        self, spec: np.ndarray, starts: list[tuple[int, float, float]]
    ) -> list[tuple[float, float, tuple[complex, complex]]]:
        """Joint ML refinement of delay ``tau`` (samples) and Doppler ``f`` (cycles/pulse) of
        every block ``i`` of ``spec`` (n, 2, P, nr) with a start ``(i, tau, f)``.

        Maximises J = sum_s |r_s(tau, f)|^2 / E(tau), r_s = sum_{p,k} spec[s,p,k]
        e^{2j pi (f_k tau - f p)} / nr (the compressed, Doppler-filtered output at a fractional
        cell), E the in-gate energy of the pulse model, by Newton's method on log J with the
        analytic gradient and Hessian; steps are limited to half a cell and stop
        below ``NEWTON_TOL``. Returns (tau, f, r) per start, r the complex peak per subarray
        at the final point (second-order Taylor from the last evaluation). The blocks step
        together (one call per array stage for all of them); a block's numbers depend only on
        its own spectrum and start."""
        sub = spec[[i for i, _, _ in starts]]  # (m, 2, P, nr)
        taus = [tau for _, tau, _ in starts]
        fs = [f for _, _, f in starts]
        steps: list[tuple[float, float, list] | None] = [None] * len(starts)
        live = list(range(len(starts)))
        for _ in range(NEWTON_STEPS):
            rr = self._taylor(sub, taus, fs)
            still = []
            for j in live:
                rd, step = self._newton_step(rr[j], taus[j])
                if step is None:  # not at a concave point: keep the current estimate
                    steps[j] = (0.0, 0.0, rd)
                    continue
                dt, df = step
                steps[j] = (dt, df, rd)
                taus[j] += dt
                fs[j] += df
                if abs(dt) >= NEWTON_TOL or abs(df) * self.nd >= NEWTON_TOL:
                    still.append(j)
            live = still
            if not live:
                break
        return [(taus[j], fs[j], _taylor_peak(*steps[j])) for j in range(len(starts))]

    def _taylor(self, sub: np.ndarray, taus: list[float], fs: list[float]) -> list:
        """Per block j of ``sub`` (m, 2, P, nr): the (2, 3, 3) sums [s][l][j'] of
        d^j'/dtau d^l/df of sum_{p,k} sub[j,s,p,k] e^{2j pi (f_k tau - f p)} at (taus[j],
        fs[j]) (not yet divided by nr), as nested lists. complex64 throughout; every block's
        products are the one-block ones (the same elementwise loops and per-slice matmuls)."""
        t = np.array(taus, dtype=np.complex64)[:, None]
        f = np.array(fs, dtype=np.complex64)[:, None]
        et = np.exp(self._j2pi_freqs * t)[:, None, :] * self._a_pows  # (m, 3, nr)
        ef = np.exp(self._mj2pi_pulses * f)[:, None, :] * self._b_pows  # (m, 3, P)
        zk = np.matmul(sub, et.transpose(0, 2, 1)[:, None])  # (m, 2, P, 3)
        return np.matmul(ef[:, None], zk).tolist()  # (m, 2, 3, 3)

    def _newton_step(self, rr: list, tau: float) -> tuple[list, tuple[float, float] | None]:
        """One Newton step on log J from the sums ``rr`` (2, 3, 3) of one block at delay
        ``tau``: the subarrays' (r, r_tau, r_f, r_tautau, r_ff, r_tauf) and the step
        (dtau, df), None where J is not concave."""
        nr, half_bin = self.nr, 0.5 / self.nd
        gt = gf = htt = hff = htf = 0.0
        rd = []
        for s in range(SUBARRAYS):
            (a00, a10, a20), (a01, a11, _), (a02, _, _) = rr[s]
            r0_, rt, rf = a00 / nr, a10 / nr, a01 / nr
            rtt, rff, rtf = a20 / nr, a02 / nr, a11 / nr
            c0 = r0_.conjugate()
            gt += (c0 * rt).real
            gf += (c0 * rf).real
            htt += abs(rt) ** 2 + (c0 * rtt).real
            hff += abs(rf) ** 2 + (c0 * rff).real
            htf += (rt.conjugate() * rf).real + (c0 * rtf).real
            rd.append((r0_, rt, rf, rtt, rff, rtf))
        # log J = log N - log E(tau): gradient and Hessian of the log
        n0 = sum(abs(v[0]) ** 2 for v in rd)
        gt, gf, htt, hff, htf = (
            2 * gt / n0,
            2 * gf / n0,
            2 * htt / n0,
            2 * hff / n0,
            2 * htf / n0,
        )
        htt, hff, htf = htt - gt * gt, hff - gf * gf, htf - gt * gf
        e0, e1, e2 = self._gate_energy(tau)
        gt -= e1 / e0
        htt -= (e2 * e0 - e1 * e1) / (e0 * e0)
        det = htt * hff - htf * htf
        if htt >= 0 or det <= 0:
            return rd, None
        dt = min(max(-(hff * gt - htf * gf) / det, -0.5), 0.5)
        df = min(max(-(htt * gf - htf * gt) / det, -half_bin), half_bin)
        return rd, (dt, df)

    def _buffers(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Zero-padded work buffers for ``n`` blocks: fast time (n, 2, P, nr) and Doppler
        of the sum beam (n, nd, valid); only the gate part / the first P rows are written."""
        bufs = self._bufs.get(n)
        if bufs is None:
            bufs = (
                np.zeros((n, SUBARRAYS, self.P, self.nr), dtype=np.complex64),
                np.zeros((n, self.nd, self.valid), dtype=np.complex64),
            )
            self._bufs[n] = bufs
        return bufs

    def process(self, block: IQBlock) -> NodeEstimate:
        return self.process_many([block])[0]

    def process_many(self, blocks: Sequence[IQBlock]) -> list[NodeEstimate]:
        """``process`` of every block (of any nodes: the processing depends only on the
        scenario), with the array stages (dequantisation, cube statistics, pulse
        compression, Doppler FFT, power map) run on all blocks in one call each.

        Bit-identical to ``[process(b) for b in blocks]`` (every stage is elementwise or
        acts along one block's own axes; tests/test_physics.py checks it), which is what
        lets the in-process engine batch its nodes while each distributed node process
        handles its own block."""
        if not blocks:
            return []
        spec, pmaps, energies, col_power = self._front_end(blocks)
        listen = np.stack([b.listen for b in blocks])
        sensed = _mean_power(listen, np.array([b.listen_scale for b in blocks])).tolist()
        peaks = self._detect_many(pmaps)
        starts = [(i, *self._peak(pmaps[i], *pk)) for i, pk in enumerate(peaks) if pk is not None]
        fits: list[tuple[float, float, tuple[complex, complex]] | None] = [None] * len(blocks)
        for start, fit in zip(
            starts, self._refine_many(spec, starts) if starts else [], strict=True
        ):
            fits[start[0]] = fit
        return [
            self._estimate(b, fits[i], energies[i], col_power[i], sensed[i])
            for i, b in enumerate(blocks)
        ]

    def detection_statistic(self, block: IQBlock) -> np.ndarray:
        """The CFAR statistic of every range-Doppler cell of ``block`` (nd, valid): the sum
        beam's power over its local noise mean. ``process`` detects the strongest cell whose
        statistic exceeds ``threshold``."""
        pmaps = self._front_end([block])[1]
        mu, _ = self._cfar(pmaps)
        return pmaps[0] / np.maximum(mu[0], 1e-300)

    def _front_end(self, blocks: Sequence[IQBlock]):
        """Compressed spectra (n, 2, P, nr), sum-beam power maps (n, nd, valid) float64,
        pulse energies (n, P) and gate-column powers (n, G) of the blocks (lists)."""
        n = len(blocks)
        buf, dbuf = self._buffers(n)
        # dequantise straight into the zero-padded FFT buffer; y is its gate part
        bf = buf.view(np.float32)[..., : 2 * self.G]
        cubes = np.stack([b.cube for b in blocks]).reshape(bf.shape)
        scales = np.array([b.cube_scale for b in blocks], dtype=np.float32)
        np.multiply(cubes, scales[:, None, None, None], out=bf)
        yf = buf[..., : self.G].view(np.float32)
        q = np.square(yf)
        q = q[:, 0] + q[:, 1]  # (n, P, 2G): I^2 and Q^2, halves summed
        pw = q[..., 0::2] + q[..., 1::2]  # (n, P, G)
        energies = pw.sum(axis=2).tolist()
        col_power = pw.sum(axis=1, dtype=np.float64).tolist()  # (n, G)

        spec = sfft.fft(buf, axis=-1)
        spec *= self.spec_conj  # (n, 2, P, nr)
        comp = sfft.ifft(spec, axis=-1)[..., : self.valid]  # (n, 2, P, valid)
        np.add(comp[:, 0], comp[:, 1], out=dbuf[:, : self.P])  # the sum beam
        dv = sfft.fft(dbuf, axis=1).view(np.float32)  # (n, nd, 2 valid)
        q = np.square(dv)
        pmaps = (q[..., 0::2] + q[..., 1::2]).astype(np.float64)  # (n, nd, valid)
        return spec, pmaps, energies, col_power

    def _peak(self, pmap: np.ndarray, kd: int, lag: int) -> tuple[float, float]:
        """Parabolic start (delay in samples, Doppler in signed cycles/pulse) around the
        detected grid cell, on log power."""
        nd, lg = self.nd, math.log
        mid = lg(max(pmap[kd, lag], 1e-300))
        below, above = pmap[kd - 1, lag], pmap[(kd + 1) % nd, lag]
        f = kd / nd
        if below > 0 and above > 0:
            f += _parabolic(lg(below), mid, lg(above)) / nd
        f = f - 1.0 if f >= 0.5 else f
        tau = float(lag)
        if 0 < lag < self.valid - 1 and pmap[kd, lag - 1] > 0 and pmap[kd, lag + 1] > 0:
            tau += _parabolic(lg(pmap[kd, lag - 1]), mid, lg(pmap[kd, lag + 1]))
        return tau, f

    def _estimate(
        self,
        block: IQBlock,
        fit: tuple[float, float, tuple[complex, complex]] | None,
        energy: list[float],
        col_power: list[float],
        sensed: list[float],
    ) -> NodeEstimate:
        """One block's estimate from its refined echo ``fit`` (delay, Doppler, peak per
        subarray; None: nothing detected), pulse energies (P,), column powers (G,) and power
        sensed in every channel (N,)."""
        sensed = tuple(sensed)
        energy = sorted(energy)
        median = 0.5 * (energy[(self.P - 1) // 2] + energy[self.P // 2])
        collided = energy[-1] > self.coll_ratio * median
        total = sum(col_power)
        # A colliding node also raises the floor of the whole gate (its clutter-scattered
        # pulses): compare the interference-plus-noise in the gate with what passive
        # listening found in this channel (no radar transmits while nodes listen).
        listened = self.coll_ratio * sensed[block.channel]
        if fit is None:
            noise_w = total / (2 * self.P * self.G)
            return self._no_detection(block, collided or noise_w > listened, noise_w, sensed)
        tau, f, (r0, r1) = fit

        # Interference + noise: the cube's energy minus its projection on the fitted echo
        # (per half |r|^2 / (P E)), per remaining complex degree of freedom. Unlike a
        # mask around the peak, the echo's band-limited tails do not leak into it.
        pe = self.P * self._gate_energy(tau)[0]
        fit = (abs(r0) ** 2 + abs(r1) ** 2) / pe
        noise_w = max(total - fit, 1e-300) / (2 * self.P * self.G - SUBARRAYS)
        # echo power per sample on the sum beam (r0 + r1) / sqrt(2), less its noise
        amp2 = (0.5 * abs(r0 + r1) ** 2 - noise_w * pe) / pe**2
        # The floor test must not mistake what the echo fit leaves behind at very high SINR
        # (measured: up to ~-47 dB of the echo power) for a raised floor, so the excess must
        # also exceed -30 dB of the echo.
        excess = noise_w - sensed[block.channel]
        collided = collided or (noise_w > listened and excess > ECHO_RESIDUAL * max(amp2, 0.0))
        gamma = max(amp2, 1e-30) / noise_w
        return self._detection(block, collided, tau, f, gamma, r1 * r0.conjugate(), noise_w, sensed)

    def _detection(self, block, collided, tau, f, gamma, cross, noise_w, sensed) -> NodeEstimate:
        """The estimate of a detected echo at delay ``tau`` (samples into the gate), Doppler
        ``f`` (cycles/pulse), sum-beam SINR ``gamma`` and half-1 x conj(half-0) ``cross``;
        the angle's sigma carries the main-lobe check (crn_hil.dsp.main_lobe)."""
        s = self.s
        post = gamma * self.gain
        lam = s.wavelength_m(block.channel)
        range_m = float((block.gate_start + tau) * C_MPS / (2 * s.sample_rate_hz))
        u = sine_from_phase(s, cmath.phase(cross), lam)
        crb_u = float(sin_angle_crb(s, post, lam))
        return NodeEstimate(
            frame=block.frame,
            node=block.node,
            channel=block.channel,
            detected=True,
            collided=collided,
            range_m=range_m,
            radial_velocity_mps=float(-f / s.radar.pri_s * lam / 2),
            sin_angle=u,
            sinr_db=10 * math.log10(gamma),
            post_sinr_db=10 * math.log10(post),
            range_sigma_m=float(range_crb_m(s, post)),
            velocity_sigma_mps=float(velocity_crb_mps(s, post, lam)),
            # outside the main lobe the angle is ambiguous (crn_hil.dsp.main_lobe)
            sin_angle_sigma=self.lobe.sin_sigma(u, crb_u, gamma * noise_w, range_m, block.channel),
            noise_power_w=noise_w,
            sensed_power_w=sensed,
            gate_start=block.gate_start,
            pointing_rad=block.pointing_rad,
        )

    def _no_detection(self, block, collided, noise_w, sensed) -> NodeEstimate:
        return NodeEstimate(
            frame=block.frame,
            node=block.node,
            channel=block.channel,
            detected=False,
            collided=collided,
            range_m=None,
            radial_velocity_mps=None,
            sin_angle=None,
            sinr_db=None,
            post_sinr_db=None,
            range_sigma_m=None,
            velocity_sigma_mps=None,
            sin_angle_sigma=None,
            noise_power_w=noise_w,
            sensed_power_w=sensed,
            gate_start=block.gate_start,
            pointing_rad=block.pointing_rad,
        )


def _mean_power(q: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Mean power per channel of int16 listening blocks (n, N, S, 2) with scales (n,) in
    V/count: (n, N) float64."""
    power = np.einsum("nksi,nksi->nk", q, q, dtype=np.float64)
    return power * (np.asarray(scales, dtype=np.float64) ** 2 / q.shape[-2])[:, None]
