"""ci16 quantisation: the one sample format on the bus, in recordings and on the tape.

A block is stored as interleaved int16 I/Q (SigMF ``ci16_le``) with one float scale
(volts per count). Every consumer works on the dequantised values, so an in-process run,
a distributed run and a replay all see identical samples.

Also here: fast circular complex Gaussian samples (thermal noise, interference), drawn by
the exact polar (Box-Muller) construction on raw generator words, a fifth of the cost
of ``standard_normal``.
"""

from __future__ import annotations

import math

import numpy as np

FULL_SCALE = 32767
_INV_FULL_SCALE = 1.0 / FULL_SCALE

PHASE_BITS = 10
AMPLITUDE_BITS = 32 - PHASE_BITS
_PHASE_MASK = np.uint32(2**PHASE_BITS - 1)
_PHASORS = np.exp(2j * np.pi * np.arange(2**PHASE_BITS) / 2**PHASE_BITS).astype(np.complex64)
_PHASORS.setflags(write=False)


def _scale_of(peak: float) -> float:
    # float32 scale so the value round-trips exactly through any float32/float64 codec
    return float(np.float32(peak * _INV_FULL_SCALE)) if peak > 0 else 1.0


def quantize(x: np.ndarray) -> tuple[np.ndarray, float]:
    """Complex array -> (int16 array of shape x.shape + (2,), scale in V/count)."""
    flat = np.ascontiguousarray(x, dtype=np.complex64).view(np.float32)
    peak = float(max(flat.max(initial=0.0), -flat.min(initial=0.0)))
    scale = _scale_of(peak)
    q = np.rint(flat * np.float32(1.0 / scale)).astype(np.int16)
    return q.reshape(x.shape + (2,)), scale


def quantize_many(x: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """``quantize`` applied to every ``x[i]`` at once: int16 x.shape + (2,), scales (len(x),).

    Bit-identical to ``[quantize(x[i]) for i in range(len(x))]``.
    """
    flat = np.ascontiguousarray(x, dtype=np.complex64).view(np.float32).reshape(len(x), -1)
    peak = np.maximum(flat.max(axis=1, initial=0.0), -flat.min(axis=1, initial=0.0))
    scales = [_scale_of(float(p)) for p in peak]
    inv = np.array([np.float32(1.0 / s) for s in scales], dtype=np.float32)
    counts = flat * inv[:, None]
    q = np.empty(counts.shape, dtype=np.int16)
    np.rint(counts, out=q, casting="unsafe")  # whole numbers within int16: the cast is exact
    return q.reshape(x.shape + (2,)), scales


def dequantize(q: np.ndarray, scale: float) -> np.ndarray:
    """int16 (..., 2) -> complex64 (...)."""
    f = q.astype(np.float32)
    f *= np.float32(scale)
    return f.view(np.complex64).reshape(q.shape[:-1])


def complex_gaussian(rng: np.random.Generator, shape: tuple[int, ...], power) -> np.ndarray:
    """Circular complex Gaussian samples, complex64 ``shape``, mean power ``power``.

    ``power`` is a scalar or broadcasts against ``shape`` (e.g. one level per channel).
    Polar construction from one 32-bit word of the generator per sample (half a raw 64-bit
    draw): the top 22 bits give u uniform on [0, 1), |z|^2 = -power * ln(1 - u) is
    exponential (tail cut at 15.2x the mean power, probability 2.4e-7); the low 10 bits
    give the phase, uniform on a 1024-point circle (E[z^2] = 0 exactly; the phase step,
    6e-3 rad, is white and ~55 dB below the sample, far under anything a node estimates).
    Costs ~60 % of drawing a float32 uniform plus a uint16 phase per sample.
    """
    n = math.prod(shape)
    x = rng.bit_generator.random_raw((n + 1) // 2).view(np.uint32)[:n]
    z = _PHASORS.take((x & _PHASE_MASK).view(np.int32))  # < 2**10: int32 is exact
    x >>= np.uint32(PHASE_BITS)
    u = x.astype(np.float32)
    u *= np.float32(-(2.0**-AMPLITUDE_BITS))
    np.log1p(u, out=u)
    np.negative(u, out=u)
    np.sqrt(u, out=u)
    z *= u
    z = z.reshape(shape)
    p = np.asarray(power, dtype=np.float32)
    z *= np.sqrt(p) if p.ndim else np.float32(np.sqrt(p))
    return z
