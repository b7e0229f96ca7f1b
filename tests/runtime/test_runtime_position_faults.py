"""A real drone process whose autopilot's position stream stops or turns implausible.

The copter (a thread) stops sending GLOBAL_POSITION_INT, or sends it with latitude
INT32_MAX and a valid CRC, 9 s after boot while the drone flies its slot.  Over the
failsafe's whole hold (``failsafe_land_s``, shortened here from 30 s to 10 s; then the
drone would leave and land) the drone may move at most 3 m and climb at most 1 m (true
positions), and it logs the failsafe once.  Each run is bounded (about 25 s).
"""

from __future__ import annotations

import asyncio
import json
import threading
from pathlib import Path

import numpy as np
import pytest
from runtime_rig import AgentRig

pytestmark = [pytest.mark.network, pytest.mark.slow]

FAULT_AT_S = 9.0
#: the failsafe's hold before it leaves and lands (AgentConfig.failsafe_land_s), all watched
WATCH_S = 10.0
SAMPLE_S = 0.2  # the true position is sampled this often (s)


@pytest.mark.parametrize("fault", ["stop", "garbage"])
def test_position_fault_holds_the_copter(tmp_path: Path, agent_rig: AgentRig, fault: str) -> None:
    agent, sim, _ = agent_rig(
        link_timeout_s=2.0,
        failsafe_land_s=WATCH_S,
        copter={"position_fault": fault, "position_fault_at_s": FAULT_AT_S},
        exit_timeout_s=3.0,
        seed=1,
    )
    samples: list[tuple[float, np.ndarray]] = []
    stop = threading.Event()

    def copter() -> None:
        sim.run(duration_s=FAULT_AT_S + WATCH_S + 10.0, stop=stop.is_set)

    thread = threading.Thread(target=copter)
    thread.start()

    async def scenario() -> None:
        run = asyncio.create_task(agent.run())
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        while loop.time() - t0 < FAULT_AT_S + WATCH_S and not run.done():
            samples.append((loop.time() - t0, sim.position_ned.copy()))
            await asyncio.sleep(SAMPLE_S)
        assert agent.stop_event is not None
        agent.stop_event.set()
        await asyncio.wait_for(run, timeout=15.0)

    try:
        asyncio.run(scenario())
    finally:
        stop.set()
        thread.join(timeout=5)
        sim.close()
    assert agent.core.config.failsafe_land_s == WATCH_S  # the hold watched is the core's
    # at the fault the drone was flying; over the failsafe's hold it held
    at = [p for t, p in samples if t >= FAULT_AT_S]
    assert len(at) > WATCH_S / SAMPLE_S * 2 / 3  # sampled over the whole hold
    start = at[0]
    moved = max(float(np.hypot(*(p[:2] - start[:2]))) for p in at)
    climbed = max(float(start[2] - p[2]) for p in at)  # NED: up is negative z
    assert start[2] < -1.0, "the drone should be airborne when the fault starts"
    assert moved <= 3.0 and climbed <= 1.0, (moved, climbed)
    events = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    failsafes = [e for e in events if e["event"] == "failsafe"]
    want = "position_stale" if fault == "stop" else "position_implausible"
    assert [e["reason"] for e in failsafes][:1] == [want]
