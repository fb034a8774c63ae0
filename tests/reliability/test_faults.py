"""Faults with real processes (the bench's scenarios, shorter): the router killed, a silent
partition that heals (policy continue and abort), a 20-second soak. bench/reliability.py runs them
at full length and prints the figures."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(120)

_BENCH = Path(__file__).resolve().parents[2] / "bench" / "reliability.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("couav_bench_reliability", _BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_router_killed_agents_keep_synchronising_peer_to_peer(bench, tmp_path):
    r = bench.run_router_kill(tmp_path, steps_after=3)
    assert r["router_kill_step0_released"]
    assert r["router_kill_releases_after"] == 6, r
    assert r["router_kill_members_lost"] == 0, r
    assert r["router_kill_sync_continued"] is True


def test_silent_partition_is_detected_within_the_lease(bench, tmp_path):
    lease_ms = 4000
    r = bench.run_partition(tmp_path, lease_ms=lease_ms)
    assert r["partition_losses_before_cut"] == 0, r
    assert None not in r["partition_detect_s_each"], r
    # not before the lease could have run out, and within the lease plus 1 s
    assert all(
        lease_ms / 1000 - 1.5 <= d <= lease_ms / 1000 + 1.0 for d in r["partition_detect_s_each"]
    ), r
    assert r["partition_continued_alone"], r  # policy continue: each side goes on without the other
    # healed: the sessions come back through the relay, and the task goes on as declared: step 2
    # released on each side, without waiting for the member it lost (lost stays lost for the task)
    assert r["partition_heal_reconnect_s"] is not None, r
    assert r["partition_heal_policy_kept"], r


def test_partition_with_policy_abort_aborts_and_stays_aborted_when_it_heals(bench, tmp_path):
    r = bench.run_partition(tmp_path, lease_ms=3000, policy="abort")
    assert r["partition_losses_before_cut"] == 0, r
    assert r["partition_detect_s"] is not None and r["partition_detect_s"] <= 3.0 + 1.0, r
    assert r["partition_aborted"], r  # both sides abort at step 1
    assert r["partition_heal_reconnect_s"] is not None, r
    assert r["partition_heal_policy_kept"], (
        r
    )  # arriving again after the heal: aborted at once, not resumed


def test_a_soak_loses_nothing(bench, tmp_path):
    """20 UAVs' statuses at 10 Hz and events at 1 Hz for 20 s (the minute's soak with its memory
    figure is bench/reliability.py's: docs/benchmarks.md)."""
    r = bench.run_soak(tmp_path, seconds=20.0, n_uavs=20, per_process=10)
    assert r["soak_messages_expected"] == 20 * 200 and r["soak_events_expected"] == 20 * 20
    assert r["soak_messages_lost"] == 0 and r["soak_duplicates"] == 0, r
    assert r["soak_events_lost"] == 0 and r["soak_event_duplicates"] == 0, r
    assert r["soak_messages_received"] >= 20 * 190, (
        r
    )  # the first messages may go before links are up, no more
    assert r["soak_memory_growth_pct"] < 5.0, r
