"""The LFM pulse at complex baseband and its spectrum (shared by emulator and node)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.fft as sfft


@lru_cache(maxsize=16)
def lfm_pulse(samples: int) -> np.ndarray:
    """Unit-modulus LFM chirp sweeping the full sampled band (-fs/2 .. +fs/2) in ``samples``."""
    n = np.arange(samples)
    # instantaneous frequency (in cycles/sample) goes linearly from -1/2 to +1/2
    phase = np.pi * (n**2 / samples - n)
    pulse = np.exp(1j * phase).astype(np.complex64)
    pulse.setflags(write=False)
    return pulse


@lru_cache(maxsize=16)
def pulse_spectrum(samples: int, nfft: int) -> np.ndarray:
    """FFT of the pulse zero-padded to ``nfft`` (read-only)."""
    spec = np.fft.fft(lfm_pulse(samples), nfft).astype(np.complex64)
    spec.setflags(write=False)
    return spec


@lru_cache(maxsize=16)
def fft_freqs(nfft: int) -> np.ndarray:
    """Signed normalised frequencies (cycles/sample) of an ``nfft`` FFT (read-only)."""
    f = np.fft.fftfreq(nfft)
    f.setflags(write=False)
    return f


@lru_cache(maxsize=16)
def _minus_two_pi_freqs(nfft: int) -> np.ndarray:
    out = (-2 * np.pi * fft_freqs(nfft)).astype(np.float32)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=16)
def _gather_index(count: int, nfft: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat-index parts of ``delayed_pulses``' gather: each row's start in the (count, nfft)
    result, (count, 1), and the output samples 0 .. length - 1, (1, length) (read-only)."""
    starts = np.arange(count)[:, None] * nfft
    gate = np.arange(length)[None, :]
    for a in (starts, gate):
        a.setflags(write=False)
    return starts, gate


def delay_ramps(delays: np.ndarray, nfft: int) -> np.ndarray:
    """exp(-2j pi f tau) on the ``nfft`` FFT frequencies f (``fft_freqs``) for delays tau in
    [0, 1) samples, complex64 (len, nfft); |phase| <= pi, so float32 keeps it to ~1e-7 rad."""
    phase = np.outer(np.asarray(delays, dtype=np.float32), _minus_two_pi_freqs(nfft))
    out = np.empty(phase.shape, dtype=np.complex64)
    out.real = np.cos(phase)
    out.imag = np.sin(phase)
    return out


def delayed_pulses(samples: int, nfft: int, delays: np.ndarray, length: int) -> np.ndarray:
    """Band-limited pulses delayed by fractional ``delays`` (samples); shape (len, length).

    The receiver is ideally band-limited to the sampled band, so a delay is a phase ramp
    on the pulse spectrum (``nfft``-periodic): the fractional part of each delay is applied
    as the ramp, the whole part as an exact circular shift of the result. Pulses whose
    delay puts them outside [-samples, length) are zero.
    """
    delays = np.asarray(delays, dtype=float)
    whole = np.floor(delays)
    ramp = delay_ramps(delays - whole, nfft)
    ramp *= pulse_spectrum(samples, nfft)
    base = sfft.ifft(ramp, axis=-1, overwrite_x=True)
    starts, gate = _gather_index(len(delays), nfft, length)
    index = gate - whole.astype(np.int64)[:, None]
    index %= nfft
    index += starts
    out = base.ravel().take(index)
    outside = (delays <= -samples) | (delays >= length)
    out[outside] = 0
    return out
