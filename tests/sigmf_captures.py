"""Synthesised SigMF captures for the tests: band-limited noise per channel at known levels
(dB of full scale), on a small scenario whose frames are short, written with the ``sigmf``
package as an SDR tool would. Never downloaded: every sample is made here."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from sigmf import SigMFFile

from crn_hil.rf.channeliser import ChannelBank
from crn_hil.scenario_files import load_scenario, scenario_to_toml
from crn_hil.seeding import keyed_rng

FS = 120e6  # wideband capture rate: 6 channel widths, the quick profile's 5 channels inside
LEVELS_DB = np.array([-32.0, -22.0, -37.0, -17.0, -27.0])  # per channel, dB of full scale
FRAMES = 24
COMPONENT = {
    "ci16_le": "<i2",
    "ci16_be": ">i2",
    "ci32_le": "<i4",
    "ci8": "i1",
    "cu8": "u1",
    "cu16_le": "<u2",
    "cf32_le": "<f4",
    "cf64_be": ">f8",
}


def small_scenario(frames: int = FRAMES, **interference):
    """The quick profile with 12-PRI frames and an 8-pulse dwell: short captures."""
    s = load_scenario("quick")
    radar = dataclasses.replace(s.radar, frame_pulses=12, dwell_pulses=8)
    inter = dataclasses.replace(s.interference, **interference)
    return dataclasses.replace(s, radar=radar, interference=inter).with_frames(frames)


def band_centre(s) -> float:
    """3 MHz above the middle of the channels, so no channel sits symmetrically."""
    return (s.centre_hz(0) + s.centre_hz(s.channels.count - 1)) / 2 + 3e6


def origin_of(fs: float, s) -> int:
    return ChannelBank(fs, s.sample_rate_hz, np.zeros(1)).half_length


def band_noise(s, fs, fc, n, levels_db, seed, envelopes=None) -> np.ndarray:
    """Complex noise, white inside each channel at ``levels_db`` (mean power, full scale 1),
    nothing between or outside; ``envelopes[ch]`` multiplies channel ch's amplitude."""
    rng = keyed_rng(seed, "test-capture")
    white = np.fft.fft(rng.standard_normal(n) + 1j * rng.standard_normal(n)) / np.sqrt(2)
    f = np.fft.fftfreq(n, 1 / fs) + fc
    envelopes = envelopes or {}
    steady = np.zeros(n, complex)
    out = np.zeros(n, complex)
    for ch, lev in enumerate(levels_db):
        band = np.abs(f - s.centre_hz(ch)) < s.channels.bandwidth_hz / 2
        amp = np.sqrt(10 ** (lev / 10) * fs / s.channels.bandwidth_hz)
        if ch in envelopes:
            one = np.zeros(n, complex)
            one[band] = white[band] * amp
            out += np.fft.ifft(one) * envelopes[ch]
        else:
            steady[band] = white[band] * amp
    return out + np.fft.ifft(steady)


def capture_samples(s, frames: int, fs: float = FS) -> int:
    return origin_of(fs, s) + int((frames * s.frame_s) * fs) + 4096


def write_sigmf(base: Path, z: np.ndarray, fs: float, fc: float, datatype: str = "ci16_le"):
    """Write complex samples (S,) or (S, C) as a SigMF recording; returns the meta path."""
    z = z.reshape(len(z), -1)
    comp = np.stack([z.real, z.imag], axis=-1)
    dt = np.dtype(COMPONENT[datatype])
    if dt.kind in "iu":
        full = 2.0 ** (8 * dt.itemsize - 1)
        comp = np.rint(comp * full + (full if dt.kind == "u" else 0))
        comp = np.clip(comp, np.iinfo(dt).min, np.iinfo(dt).max)
    data = base.with_name(base.name + ".sigmf-data")
    comp.astype(dt).tofile(data)
    meta = SigMFFile(
        metadata={
            "global": {
                "core:datatype": datatype,
                "core:sample_rate": fs,
                "core:num_channels": z.shape[1],
                "core:hw": "synthesised SDR",
                "core:description": "test capture",
            },
            "captures": [
                {
                    "core:sample_start": 0,
                    "core:frequency": fc,
                    "core:datetime": "2024-05-01T12:00:00Z",
                }
            ],
            "annotations": [{"core:sample_start": 0, "core:sample_count": len(z)}],
        },
        data_file=data,  # computes core:sha512
    )
    meta.tofile(base)
    return base.with_name(base.name + ".sigmf-meta")


def ci16(z: np.ndarray) -> np.ndarray:
    comp = np.stack([z.real, z.imag], axis=-1)[:, None, :]
    return np.rint(comp * 32768).clip(-32768, 32767).astype("<i2")


def capture_dir(d: Path, frames: int, seed: int) -> Path:
    """``d/small.toml`` (``small_scenario(frames)``) and ``d/wide.sigmf-meta``: steady
    band-limited noise at LEVELS_DB in each of its 5 channels, ``frames`` frames long."""
    s = small_scenario(frames)
    (d / "small.toml").write_text(scenario_to_toml(s))
    z = band_noise(s, FS, band_centre(s), capture_samples(s, frames), LEVELS_DB, seed)
    write_sigmf(d / "wide", z, FS, band_centre(s))
    return d
