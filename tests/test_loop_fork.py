"""The shared start-up (`StartedLoops`): a forked loop goes on exactly as a fresh one.

The loop tests fork their loops from one start-up per config instead of stepping each from
zero; this is the check that a fork with faults added is the loop `make_loop` would build.
"""

from __future__ import annotations

import numpy as np
import pytest

from firmware_host.core.state_machine import FaultReason, State
from tests.loop_support import STARTED_S, StartedLoops, Trace, make_loop, no_weight, run

# Bus frames dropped at random (the plant's noise generator), a jammed pulley, a wire breaking,
# while the scripted pendant jogs.
FAULTS = ["drop-frames@2.8:fraction=0.3,duration=0.3", "stuck-motor@2.6:device=1",
          "wire-break@3.4:device=2"]
SCRIPT = "wait 2.5; jog 0.4 for 1"


def _same(fork: Trace, fresh: Trace) -> None:
    assert len(fork.reports) == len(fresh.reports)
    for forked, made in zip(fork.reports, fresh.reports, strict=True):
        assert repr(forked) == repr(made)  # every field, floats to the last bit
    for forked_truth, made_truth in zip(fork.truths, fresh.truths, strict=True):
        assert np.array_equal(forked_truth.theta_rad, made_truth.theta_rad)
        assert np.array_equal(forked_truth.pulley_rad, made_truth.pulley_rad)
    assert fork.heartbeats == fresh.heartbeats


@pytest.mark.slow
def test_a_forked_loop_with_faults_goes_on_as_a_fresh_one(started_loops: StartedLoops) -> None:
    sim = no_weight()
    forked, trace = started_loops.fork(sim=sim, script=SCRIPT, faults=FAULTS)
    with forked:
        run(forked, 1.5, trace)
    with make_loop(sim=sim, script=SCRIPT, faults=FAULTS) as fresh:
        made = run(fresh, STARTED_S + 1.5)
    assert fresh.executive.machine.fault_reason is not FaultReason.NONE  # the faults acted
    _same(trace, made)
    assert forked.executive.machine.fault_reason is fresh.executive.machine.fault_reason


def test_two_forks_do_not_share_state(started_loops: StartedLoops) -> None:
    first, _ = started_loops.fork(faults=["motor-fault@2.6"])
    second, trace = started_loops.fork()
    with first, second:
        run(first, 0.3)
        run(second, 0.3, trace)
    assert first.executive.machine.state is State.FAULT
    assert second.executive.machine.state is State.RUN


def test_a_fault_before_the_fork_is_refused(started_loops: StartedLoops) -> None:
    with pytest.raises(ValueError, match=r"start before the fork"):
        started_loops.fork(faults=["wire-break@1"])
