"""The FIFO queue and pre-emption, with jobs that are plain coroutines."""

import asyncio

import pytest

from couav.agent.queue import CRITICAL, NORMAL, OPERATOR, CommandQueue, Job, QueueRefused


class Harness:
    def __init__(self):
        self.reports = []
        self.started = []
        self.q = CommandQueue(
            lambda job, state, reason: self.reports.append((job.job_id, state, reason))
        )

    def job(self, jid, dur=0.01, rank=NORMAL, fail=None):
        async def run():
            self.started.append(jid)
            await asyncio.sleep(dur)
            if fail:
                raise RuntimeError(fail)

        return Job(jid, "test", run, rank=rank)


async def until(pred, timeout=2.0):
    for _ in range(int(timeout / 0.005)):
        if pred():
            return
        await asyncio.sleep(0.005)
    raise AssertionError("condition not reached")


def test_fifo_order_and_failures():
    async def main():
        h = Harness()
        runner = asyncio.create_task(h.q.run())
        for i in range(4):
            h.q.submit(h.job(f"j{i}", fail="boom" if i == 2 else None))
        await until(lambda: len(h.reports) == 4)
        runner.cancel()
        return h

    h = asyncio.run(main())
    assert h.started == ["j0", "j1", "j2", "j3"]
    assert h.reports == [
        ("j0", "done", ""),
        ("j1", "done", ""),
        ("j2", "failed", "boom"),
        ("j3", "done", ""),
    ]


def test_high_priority_preempts_current_and_drops_pending():
    async def main():
        h = Harness()
        runner = asyncio.create_task(h.q.run())
        h.q.submit(h.job("g1", dur=5))
        h.q.submit(h.job("g2"))
        h.q.submit(h.job("g3"))
        await until(lambda: h.started == ["g1"])
        h.q.submit(h.job("hold", rank=OPERATOR))
        await until(lambda: len(h.reports) == 4)
        runner.cancel()
        return h

    h = asyncio.run(main())
    assert h.started == ["g1", "hold"]
    states = {jid: (st, r) for jid, st, r in h.reports}
    assert states["g1"] == ("failed", "pre-empted by test (hold)")
    assert states["g2"][0] == "failed" and states["g3"][0] == "failed"
    assert states["hold"] == ("done", "")


def test_lower_rank_cannot_preempt_emergency():
    async def main():
        h = Harness()
        runner = asyncio.create_task(h.q.run())
        h.q.submit(h.job("battery", dur=5, rank=CRITICAL))
        await until(lambda: h.started == ["battery"])
        with pytest.raises(QueueRefused, match="outranks"):
            h.q.submit(h.job("hold", rank=OPERATOR))
        h.q.submit(h.job("after"))  # a normal one waits behind it
        assert len(h.q) == 1 and h.q.current.job_id == "battery"
        h.q.drop_all("link lost")
        await until(lambda: len(h.reports) == 2)
        runner.cancel()
        return h

    h = asyncio.run(main())
    assert ("battery", "failed", "link lost") in h.reports and (
        "after",
        "failed",
        "link lost",
    ) in h.reports


def test_queue_full_refused():
    async def main():
        h = Harness()
        h.q._max = 2
        h.q.submit(h.job("a"))
        h.q.submit(h.job("b"))
        with pytest.raises(QueueRefused, match="full"):
            h.q.submit(h.job("c"))

    asyncio.run(main())


def test_stopping_reports_running_job():
    async def main():
        h = Harness()
        runner = asyncio.create_task(h.q.run())
        h.q.submit(h.job("long", dur=5))
        await until(lambda: h.started == ["long"])
        runner.cancel()
        with pytest.raises(asyncio.CancelledError):
            await runner
        return h

    h = asyncio.run(main())
    assert h.reports == [("long", "failed", "the agent is stopping")]
