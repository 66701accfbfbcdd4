"""The batched lockstep engine: every run of a batch gives what it gives alone, bit for bit
(per-frame metrics, run-level values and every message of every frame)."""

import hashlib

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crn_hil.io.log import codec
from crn_hil.policies import policy_ids
from crn_hil.rf.geometry import make_geometry
from crn_hil.rf.interference import SynthesizedInterference
from crn_hil.run.engine import RunInputs, auto_batch_size, run_batch, run_trial

POLICIES = policy_ids()


class Digest:
    """Observer hashing the encoded bytes of every message of every frame."""

    def __init__(self):
        self.h = hashlib.sha256()

    def on_frame(self, rec):
        msgs = [*rec.inbox, *rec.emulated.blocks, *rec.estimates, rec.state]
        for msg in msgs:
            self.h.update(codec.encode(msg))
        self.h.update(repr(rec.commands).encode())
        self.h.update(repr(sorted(rec.metrics.items())).encode())

    def hexdigest(self):
        return self.h.hexdigest()


def _fingerprint(result, digest):
    """Everything a run produced, exactly (repr keeps every bit of a float)."""
    return (result.policy, result.trial, result.seed, repr(result.params),
            repr(result.per_frame), repr(result.extras), digest.hexdigest())  # fmt: skip


def _alone(inputs):
    d = Digest()
    r = inputs
    res = run_trial(r.scenario, r.policy_id, r.seed, r.trial, r.params, r.source, d,
                    geometry=r.geometry)  # fmt: skip
    return _fingerprint(res, d)


def _batched(inputs, batch=None):
    digests = [Digest() for _ in inputs]
    runs = [
        RunInputs(r.scenario, r.policy_id, r.seed, r.trial, r.params, r.source, r.geometry, d)
        for r, d in zip(inputs, digests, strict=True)
    ]
    results = run_batch(runs, batch=batch)
    return [_fingerprint(res, d) for res, d in zip(results, digests, strict=True)]


def test_every_policy_in_one_batch_is_the_run_alone(quick):
    s = quick.with_frames(30)
    runs = [RunInputs(s, pid, 4, trial=1) for pid in POLICIES]
    runs.append(RunInputs(s, "h-etp", 4, trial=1, params={"feedback_period": 3}))
    got = _batched(runs)
    assert got == [_alone(r) for r in runs]
    assert len({g[-1] for g in got}) == len(runs)  # the runs did differ from each other


def test_trials_frames_and_a_shared_source_mixed(quick):
    """Runs of different trials, lengths and scenarios in one batch, two of them on one
    source object (as a replay's tape), cut into batches of 2."""
    short, long = quick.with_frames(7), quick.with_frames(12)
    geo = make_geometry(long, 9)
    shared = SynthesizedInterference(long, 9, geo)
    runs = [
        RunInputs(long, "c-etp", 9, source=shared, geometry=geo),
        RunInputs(short, "random", 2, trial=2),
        RunInputs(long, "oracle", 9, source=shared, geometry=geo),
        RunInputs(long, "mc", 5, trial=5),
        RunInputs(short, "etp", 2, trial=2),
    ]
    alone = [_alone(r) for r in runs]
    assert _batched(runs) == alone
    assert _batched(runs, batch=2) == alone


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=True)  # fmt: skip
@given(
    st.lists(
        st.tuples(st.sampled_from(POLICIES), st.integers(0, 3), st.booleans()),
        min_size=2,
        max_size=5,
    )
)
def test_batch_of_k_equals_batches_of_one(quick, picks):
    s = quick.with_frames(5)
    runs = [
        RunInputs(s, pid, seed, trial=seed, params={"feedback_period": 2} if var and pid == "h-etp"
                  else None)
        for pid, seed, var in picks
    ]  # fmt: skip
    assert _batched(runs) == _batched(runs, batch=1)


def test_auto_batch_size_keeps_within_the_memory_bound(quick):
    runs = [RunInputs(quick, "random", s) for s in range(50)]
    assert auto_batch_size(runs) == 50
    one = auto_batch_size(runs[:1], memory_bytes=1)
    assert one == 1
    assert 1 < auto_batch_size(runs, memory_bytes=20 << 20) < 50


def test_empty_batch():
    assert run_batch([]) == []
