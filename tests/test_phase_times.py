"""Where a run's time goes: the built-in engine's phase timers and LIGGGHTS' own breakdown.

The engine reads the processor's cycle counter around each phase of its compiled step loop
(backends/numba_engine/clock.py); these tests check that the phases add up to the loop's
wall-clock time (a phase left out, or counted twice, would show as a gap or an excess), that a
pile's contacts, walls, rebuilds and body update each get time, and that reading the counter
changes no result (the same pile with the timers read is the pile whose hash
tests/test_contact_models.py pins).
"""

from __future__ import annotations

import pytest

from backends.liggghts.adapter import log_phase_seconds
from backends.numba_engine import NumbaBackend
from doe_straw.virtual import get_test

# a small pile (above the 600 spheres of the chunked path) on the test's own scene
PILE = {"tube_inner_diameter_mm": 60, "tube_height_mm": 40, "n_straws": 250, "n_spheres": 3,
        "lift_speed_m_s": 0.1, "fill_max_s": 0.3, "settle_max_s": 0.3, "seed": 1, "min_apex_ratio": 0.0}


@pytest.fixture(scope="module")
def pile_phases():
    out = get_test("lifting-cylinder").run(NumbaBackend(threads=1), options=PILE, progress=False)
    return out.result.diagnostics


def test_the_phases_of_the_compiled_loop_add_up_to_its_time(pile_phases):
    ph = pile_phases.extra["phase_seconds"]
    if ph["body_update"] is None:
        pytest.skip("this processor has no cycle counter readable by LLVM (llvm.readcyclecounter returned 0)")
    loop = ph["compiled_loop"]
    assert loop > 0
    inner = (ph["wall_motion"] + ph["neighbour_rebuild"] + ph["chunk_rebalance"] + ph["near_pairs"] + ph["contacts"]
             + ph["body_update"] + ph["other_compiled"])
    # the conversion uses this run's own ticks-to-seconds ratio, so the parts sum to the loop
    assert inner == pytest.approx(loop, rel=1e-3)
    # one thread: the chunks' contact passes are the contact phase less its launch and the reactions
    assert ph["sphere_sphere"] + ph["sphere_wall"] <= ph["contacts"] * (1 + 1e-6)
    assert ph["sphere_sphere"] + ph["sphere_wall"] + ph["wall_reactions"] >= 0.8 * ph["contacts"]
    # a flowing pile: contacts with straws and with the tube and disc, rebuilds, body updates
    for name in ("sphere_sphere", "sphere_wall", "neighbour_rebuild", "body_update"):
        assert ph[name] > 0.01 * loop, name
    assert pile_phases.extra["neighbour_rebuilds"] > 10
    # the Python between the compiled calls is timed too and is small
    assert 0 <= ph["recording"] + ph["at_rest_checks"] + ph["stage_setup"] < 0.2 * pile_phases.wall_time_s + 1.0


def test_liggghts_log_breakdown_is_summed_over_runs():
    # two `run` commands of a LIGGGHTS 3.8 log (the lines as the program prints them)
    log = """Loop time of 0.5 on 1 procs for 100 steps with 5 atoms, finish time Sun Dec 20 2026
Pair  time (%) = 0.1 (20.0)
Neigh time (%) = 0.05 (10.0)
Comm  time (%) = 0.001 (0.2)
Outpt time (%) = 0.02 (4.0)
Other time (%) = 0.329 (65.8)
step output ...
Loop time of 1.5 on 1 procs for 300 steps with 5 atoms, finish time Sun Dec 20 2026
Pair  time (%) = 0.4 (26.7)
Neigh time (%) = 0.1 (6.7)
Comm  time (%) = 0.002 (0.1)
Outpt time (%) = 0.05 (3.3)
Other time (%) = 0.948 (63.2)
"""
    ph = log_phase_seconds(log)
    assert ph == {"pair": 0.5, "neighbour": 0.15, "communication": 0.003, "output": 0.07, "other": 1.277,
                  "loop": 2.0}
    assert sum(v for k, v in ph.items() if k != "loop") == pytest.approx(ph["loop"])
    assert log_phase_seconds("no timing here") == {}
