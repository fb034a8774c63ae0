"""ReplayGuard: fresh and increasing per sender, or refused with the reason."""

from __future__ import annotations

import threading

import pytest

from couav.errors import ValidationError
from couav.transport.actions import parse as parse_action
from couav.transport.replay import ReplayGuard
from couav.transport.schemas import Command


class Clock:
    def __init__(self, t: float = 1_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock():
    return Clock()


def test_fresh_increasing_commands_pass(clock):
    g = ReplayGuard(10.0, clock=clock)
    assert g.admit(1, clock.t, "gs") is None
    assert g.admit(2, clock.t - 9.9, "gs") is None
    assert g.admit(1, clock.t, "mission") is None  # per sender
    assert g.accepted == 3 and g.last_seq("gs") == 2


def test_stale_command_names_its_age_and_the_window(clock):
    g = ReplayGuard(10.0, clock=clock)
    assert g.admit(1, clock.t - 42.0, "gs") == "stale: sent 42 s ago, window 10 s"
    assert g.last_seq("gs") is None  # a refused command changes nothing
    assert g.rejected["stale"] == 1


def test_command_from_the_future_is_refused(clock):
    g = ReplayGuard(10.0, clock=clock)
    assert g.admit(1, clock.t + 30.0, "gs").startswith("from the future: sent 30 s ahead")
    assert g.admit(1, clock.t + 5.0, "gs") is None  # small skew is within the window


def test_replayed_seq_is_refused_and_says_from_whom(clock):
    g = ReplayGuard(10.0, clock=clock)
    assert g.admit(17, clock.t, "gs") is None
    assert g.admit(17, clock.t, "gs") == "replayed: seq 17 already seen from gs"
    assert (
        g.admit(16, clock.t, "gs") == "replayed: seq 16 from gs is not after the last accepted 17"
    )
    assert g.admit(18, clock.t, "gs") is None
    assert g.rejected == {"stale": 0, "future": 0, "replayed": 2}


def test_check_does_not_record(clock):
    g = ReplayGuard(10.0, clock=clock)
    assert g.check(5, clock.t, "gs") is None
    assert g.check(5, clock.t, "gs") is None
    assert g.admit(5, clock.t, "gs") is None
    assert g.check(5, clock.t, "gs").startswith("replayed")


def test_window_boundary_and_time_passing(clock):
    g = ReplayGuard(10.0, clock=clock)
    sent = clock.t
    clock.t += 10.0
    assert g.check(1, sent, "gs") is None  # exactly at the window: still fresh
    clock.t += 0.5
    assert g.check(1, sent, "gs") == "stale: sent 10 s ago, window 10 s"  # age 10.5 prints as 10


def test_admit_command_uses_seq_t_and_sender(clock):
    g = ReplayGuard(10.0, clock=clock)
    cmd = Command(cmd_id="c1", action=parse_action("arm", {}), seq=3, t=clock.t, sender="gs")
    assert g.admit_command(cmd) is None
    assert g.admit_command(cmd) == "replayed: seq 3 already seen from gs"


def test_memory_is_bounded(clock):
    g = ReplayGuard(10.0, clock=clock, max_senders=3)
    for i in range(10):
        assert g.admit(1, clock.t, f"s{i}") is None
    assert [g.last_seq(f"s{i}") for i in range(10)] == [None] * 7 + [1, 1, 1]


@pytest.mark.parametrize("window", [0, -1, float("nan"), float("inf"), "10", True, 1e9])
def test_bad_window_is_a_validation_error(window):
    with pytest.raises(ValidationError, match="window"):
        ReplayGuard(window)


def test_concurrent_admits_accept_each_seq_once(clock):
    g = ReplayGuard(10.0, clock=clock)
    wins: list[int] = []
    lock = threading.Lock()

    def worker() -> None:
        for seq in range(1, 2001):
            if g.admit(seq, clock.t, "gs") is None:
                with lock:
                    wins.append(seq)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(wins) == len(set(wins))  # no seq accepted twice
    assert g.last_seq("gs") == 2000
