"""The batched medium, bulk BEAT reception and state datagrams on the medium."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.errors import ScenarioError
from encircle.sim.network import (
    BatchedMedium,
    BroadcastMedium,
    NetworkConfig,
    NetworkError,
    StateChannel,
)
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World


def _traffic(medium: BroadcastMedium, seed: int, nodes: int, sends: int) -> list[Any]:
    """Seeded random broadcasts (one crash half-way), drained one copy at a time."""
    r = np.random.default_rng(seed)
    for k in range(nodes):
        medium.add_node(k)
    out: list[Any] = []
    now = 0.0
    for i in range(sends):
        now += float(r.uniform(0.0, 0.004))
        while True:  # deliver what is due before the next send
            t = medium.next_time
            if t is None or t > now:
                break
            out.append(medium.pop_next())
        if i == sends // 2:
            medium.crash(int(r.integers(nodes)))
        sender = int(r.integers(nodes))
        medium.broadcast(sender, bytes([i % 251, sender]), now)
    while (item := medium.pop_next()) is not None:
        out.append(item)
    return out


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    loss=st.sampled_from([0.0, 0.2, 0.6]),
    dup=st.sampled_from([0.0, 0.1]),
    reorder=st.booleans(),
    total=st.booleans(),
)
def test_batched_medium_delivers_what_the_heap_medium_delivers(
    seed: int, loss: float, dup: float, reorder: bool, total: bool
) -> None:
    cfg = NetworkConfig(
        loss=loss, delay_s=(0.001, 0.02), duplicate=dup, reorder=reorder, total_order=total
    )
    a, b = BroadcastMedium(cfg, seed=seed), BatchedMedium(cfg, seed=seed)
    got_a, got_b = _traffic(a, seed, 7, 60), _traffic(b, seed, 7, 60)
    assert got_a == got_b
    assert a.stats == b.stats
    assert b.pending == 0


def test_peek_and_consume_follow_delivery_order() -> None:
    cfg = NetworkConfig(loss=0.1, delay_s=(0.001, 0.02))
    ref, med = BroadcastMedium(cfg, seed=3), BatchedMedium(cfg, seed=3)
    for m in (ref, med):
        for k in range(5):
            m.add_node(k)
        for i in range(40):
            m.broadcast(i % 5, bytes([i]), 0.002 * i, *(() if m is ref else (i,)))
    expected = []
    while (item := ref.pop_next()) is not None:
        expected.append(item)
    seen = []
    while True:
        w = med.peek(1.0)
        if not len(w):
            break
        for k in range(len(w)):
            seen.append((float(w.times[k]), int(w.receivers[k]), w.payload(k)))
            assert int(w.tags[k]) == w.payload(k)[0]
        med.consume(len(w))
    assert seen == expected
    assert med.stats.delivered == ref.stats.delivered
    assert med.stats.bytes_delivered == ref.stats.bytes_delivered


def test_radio_range_limits_the_receivers() -> None:
    med = BatchedMedium(NetworkConfig(delay_s=(0.001, 0.001), range_m=100.0), seed=0)
    for k in range(4):
        med.add_node(k)
    med.set_positions(med.index_of([0, 1, 2]), np.array([[0.0, 0, 0], [99.0, 0, 0], [101, 0, 0]]))
    med.broadcast(0, b"x", 0.0)  # node 3 has no position: in range
    got = sorted(d.receiver for d in med.pop_due(1.0))
    assert got == [1, 3]
    with pytest.raises(NetworkError):
        NetworkConfig(range_m=0.0)


def _world_doc(**network: Any) -> dict[str, Any]:
    return {
        "shape": {"kind": "circle", "harmonics": 4, "scale_m": 30.0},
        "fleet": {"drones": 14, "takeoff": "grid", "spacing_m": 3.0},
        "network": {"loss": 0.2, "duplicate": 0.05, **network},
        "events": [
            {"t_s": 6.0, "leave": 2, "silent": True},
            {"t_s": 7.0, "leave": 1},
            {"t_s": 8.0, "join": 2},
        ],
        "run": {"duration_s": 12.0, "dt_s": 0.02, "seed": 5, "log_rate_hz": 0.0},
    }


def _fingerprint(w: World) -> tuple[Any, ...]:
    st_ = w._net.stats
    return (
        w._slots.tolist(),
        w._sizes.tolist(),
        st_.sent,
        st_.delivered,
        st_.dropped,
        st_.bytes_delivered,
        w.min_separation,
        sum(c.messages_in for c in w.cores.values()),
        w.fleet.quad.position_ned.tobytes(),
    )


@pytest.mark.parametrize(
    ("state", "events"), [("direct", "step"), ("medium", "step"), ("medium", "exact")]
)
def test_bulk_path_gives_the_per_datagram_results(state: str, events: str) -> None:
    runs = {}
    for bulk in (True, False):
        doc = _world_doc(state=state, events=events)
        doc["run"]["duration_s"] = 18.0  # re-converged after the join at 8 s
        w = World(parse_scenario(doc, origin="t"), record=False, bulk=bulk)
        s = w.run().summary
        assert s["slots_distinct"] and s["collisions"] == 0
        runs[bulk] = _fingerprint(w)
        if bulk:
            assert w._board is not None and w._board.bulk_delivered > 1000
    assert runs[True] == runs[False]


@pytest.mark.parametrize("duplicate", [0.05, 0.0])
def test_skipped_start_of_step_polls_change_nothing(
    duplicate: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A step skips its first poll when nothing was sent, scheduled or removed since the
    last poll at that instant; polling every time gives the same flight, bit for bit
    (leaves, a silent crash, a join and a pose command; with and without duplicated
    copies)."""
    real = World._run_protocol_until
    runs, polls = {}, {}
    for skip in (True, False):
        count = 0

        def poll(self: World, t_end: float, skip: bool = skip) -> None:
            nonlocal count
            count += 1
            real(self, t_end)
            if not skip:
                self._polled = None  # never "nothing moved": every poll runs

        monkeypatch.setattr(World, "_run_protocol_until", poll)
        doc = _world_doc(state="medium", duplicate=duplicate)
        doc["run"]["duration_s"] = 18.0  # re-converged after the join at 8 s
        # the operator's pose command goes out at the event's step (and its repeats)
        doc["events"].append({"t_s": 10.0, "pose": {"scale_m": 32.0, "rotation_deg": 10.0}})
        w = World(parse_scenario(doc, origin="t"), record=False)
        s = w.run().summary
        assert s["slots_distinct"] and s["collisions"] == 0
        runs[skip], polls[skip] = _fingerprint(w), count
    assert runs[True] == runs[False]
    assert polls[True] < 0.6 * polls[False]  # most first polls had nothing to do


@pytest.mark.parametrize("state", ["direct", "medium"])
def test_minimum_separation_of_a_sparse_fleet(state: str) -> None:
    """No pair ever comes within the exact pairs' radius (threshold + skin): the minimum
    separation comes from the nearest distances, at least as small as any sample's."""
    positions = [[0.0, 0.0], [25.0, 0.0], [0.0, 30.0], [40.0, 40.0]]
    doc = {
        "shape": {"kind": "circle", "harmonics": 4, "scale_m": 60.0},
        "fleet": {"drones": 4, "takeoff": "explicit", "positions_m": positions},
        "network": {"loss": 0.1, "state": state},
        "run": {"duration_s": 6.0, "dt_s": 0.02, "seed": 3, "log_rate_hz": 10.0},
    }
    res = World(parse_scenario(doc, origin="t"), record=True).run()
    p = res.trajectory.position_ned.reshape(-1, 4, 3)
    gaps = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=3)
    gaps[:, np.arange(4), np.arange(4)] = np.inf
    sampled = float(gaps.min())
    assert sampled > 9.0  # beyond threshold + skin: never an exact pair
    got = res.summary["min_separation_m"]
    assert sampled - 1.0 <= got <= sampled + 1e-9
    # unrecorded (the speed runs): the same minimum, from the metric steps' nearest distances
    plain = World(parse_scenario(doc, origin="t"), record=False).run().summary
    assert plain["min_separation_m"] == got


def test_state_channel_near_rows_inner_subset_and_ghosts() -> None:
    """near(): the heard rows within the radius of their receiver (not stale), the inner
    subset flagged, their values, and ghosts (pairs gone from the list) after the listed."""
    ids = np.arange(3, dtype=np.int64)
    true = np.array([[0.0, 0, -5], [2.0, 0, -5], [6.0, 0, -5]])
    vel, slot, size = np.zeros((3, 3)), np.array([0, 1, 2]), np.full(3, 3)
    ch = StateChannel(NetworkConfig(delay_s=(0.001, 0.002)), 0, reach_m=8.0, skin_m=1.0)
    ch.send(0.0, ids, true, np.ones(3, dtype=bool), true, vel, slot, size)
    ch.receive(0.01)
    radii = (5.0, 2.5, 0.0, 0.0)  # R, guard radius, no margin, no dead reckoning
    table, recv, flags, values, heard_t = ch.near(0.01, 3.0, ids, true, radii)
    inner = np.flatnonzero(flags)
    assert np.array_equal(values, ch.table()[0][table])
    assert np.array_equal(heard_t, ch.table()[1][table])
    d = np.linalg.norm(values[:, :3] - true[recv], axis=1)
    assert sorted(np.round(d, 6).tolist()) == [2.0, 2.0, 4.0, 4.0]  # 0-2 (6 m) too far
    assert np.allclose(np.sort(d[inner]), [2.0, 2.0])
    assert np.all(np.diff(inner) > 0)
    assert ch.near(5.0, 3.0, ids, true, radii)[0].size == 0  # all stale
    # drone 2 flies off: the list is searched again and its entries stay as ghosts
    far = true.copy()
    far[2] = [60.0, 0, -5]
    ch.send(0.02, ids, far, np.zeros(3, dtype=bool), far, vel, slot, size)
    table, recv, flags, values, _ = ch.near(0.02, 3.0, ids, true, radii)
    inner = np.flatnonzero(flags)
    assert ch._gk.size == 4  # what 2 heard of 0 and 1, and they of 2
    assert int(table[-1]) >= ch._key.size and np.all(np.diff(table) > 0)  # ghosts last
    d = np.linalg.norm(values[:, :3] - true[recv], axis=1)
    assert sorted(np.round(d, 6).tolist()) == [2.0, 2.0, 4.0, 4.0]
    assert np.allclose(d[inner], 2.0) and inner.size == 2


def test_state_channel_keeps_the_latest_arrival_of_a_pair() -> None:
    """Two sends by the same drones before one receive: each pair keeps the copy that
    arrived last (as a UDP socket gives them), whichever send it came from; sends by
    other drones (the stagger's phases) never meet in one pair."""
    ids = np.arange(3, dtype=np.int64)
    true = np.array([[0.0, 0, -5], [3.0, 0, -5], [6.0, 0, -5]])
    vel, slot, size = np.zeros((3, 3)), np.array([0, 1, 2]), np.full(3, 3)
    everyone = np.ones(3, dtype=bool)
    reordered = 0
    for seed in range(20):
        ch = StateChannel(NetworkConfig(delay_s=(0.001, 0.5)), seed, reach_m=8.0)
        ch.send(0.0, ids, true, everyone, true, vel, slot, size)
        ch.send(0.01, ids, true, everyone, true + 1.0, vel, slot, size)
        (t1, i1, keys1, _, _, _, _), (t2, i2, keys2, _, _, _, _) = ch._pending
        k1, k2 = keys1[i1], keys2[i2]
        ch.receive(10.0)
        heard = ch.heard(10.0, None)
        got = {
            (int(r), int(q)): float(x)
            for r, q, x in zip(heard.receiver, heard.sender, heard.position_ned[:, 1], strict=True)
        }
        first = dict(zip(k1.tolist(), t1.tolist(), strict=True))
        for key, t in zip(k2.tolist(), t2.tolist(), strict=True):
            pair = (key & 0xFFFFFFFF, key >> 32)
            late_first = first.get(key, -1.0) > t
            reordered += late_first
            assert got[pair] == (0.0 if late_first else 1.0)
    assert reordered > 0  # the first send's copy arrived last in some pairs
    # one phase each: no drone in both sends, no pair met, each its own copy
    ch = StateChannel(NetworkConfig(delay_s=(0.001, 0.5)), 0, reach_m=8.0)
    ch.send(0.0, ids, true, np.array([True, False, True]), true, vel, slot, size)
    ch.send(0.01, ids, true, np.array([False, True, False]), true + 1.0, vel, slot, size)
    ch.receive(10.0)
    heard = ch.heard(10.0, None)
    assert sorted(zip(heard.sender.tolist(), heard.position_ned[:, 1].tolist(), strict=True)) == [
        (0, 0.0),
        (0, 0.0),
        (1, 1.0),
        (1, 1.0),
        (2, 0.0),
        (2, 0.0),
    ]


def test_state_channel_delivers_to_near_pairs_with_loss() -> None:
    ids = np.arange(4, dtype=np.int64)
    true = np.array([[0.0, 0, -5], [5.0, 0, -5], [10.0, 0, -5], [500.0, 0, -5]])
    meas = true + 0.25
    vel = np.ones((4, 3))
    slot = np.array([0, 1, 2, 3])
    size = np.full(4, 4)
    ch = StateChannel(NetworkConfig(delay_s=(0.001, 0.002)), 0, reach_m=8.0)
    ch.send(0.0, ids, true, np.ones(4, dtype=bool), meas, vel, slot, size)
    assert ch.heard(0.0, None).receiver.size == 0  # still in flight
    ch.receive(0.01)
    h = ch.heard(0.01, 3.0)
    assert sorted(zip(h.receiver.tolist(), h.sender.tolist(), strict=True)) == [
        (0, 1),
        (1, 0),
        (1, 2),
        (2, 1),
    ]
    assert np.allclose(h.position_ned, meas[h.sender])
    assert np.all(h.heard_s <= 0.01)
    assert ch.heard(10.0, 3.0).receiver.size == 0  # stale
    ch.forget(np.array([1]))
    assert ch.heard(0.01, None).receiver.size == 0
    lossy = StateChannel(NetworkConfig(loss=0.5), 1, reach_m=8.0)
    for k in range(40):
        lossy.send(0.1 * k, ids, true, np.ones(4, dtype=bool), meas, vel, slot, size)
    lossy.receive(10.0)
    assert 0 < lossy.stats.dropped < 4 * 40
    assert lossy.stats.delivered + lossy.stats.dropped == 4 * 40


def test_medium_state_is_what_each_drone_received() -> None:
    ages = {}
    for loss in (0.0, 0.5):
        doc = _world_doc(state="medium", loss=loss)
        doc["events"] = []
        w = World(parse_scenario(doc, origin="t"), record=False)
        w.run(until_s=4.0)
        known = w.fleet.gps.position_ned
        pos, vel, tgt, pairs, guard = w._received_state(known, w.fleet.gps.velocity_ned)
        n = len(w.fleet.ids)
        assert pos.shape == vel.shape == tgt.shape == (n + len(pairs), 3)
        assert len(pairs) > 0 and np.all(pairs[:, 0] < n)
        assert np.array_equal(pairs[:, 1], n + np.arange(len(pairs)))
        # the guard's candidates: every heard row (dead-reckoned) within its radius, and
        # no row heard beyond its radius + the margin + its dead-reckoning drift + the
        # half margin its receiver may have moved since the row was tested
        av = w.config.avoidance
        d = np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1)
        inside = {tuple(x) for x in pairs[d <= av.guard_radius_m - 1e-4].tolist()}
        listed = {tuple(x) for x in guard.tolist()}
        c = len(pairs)
        heard_d = np.linalg.norm(pos[pairs[:, 0]] - w._heard._hpos[:c], axis=1)
        drift = av.extrapolate_max_s * np.linalg.norm(vel[n:], axis=1)
        cut = av.guard_radius_m + 1.5 * w._heard.margin_m + drift
        assert inside <= listed <= {tuple(x) for x in pairs[heard_d <= cut + 1e-4].tolist()}
        assert w.state_channel is not None
        h = w.state_channel.heard(w.time, 3.0)
        ids = w.fleet.ids.tolist()
        p = w.fleet.quad.position_ned
        ri = np.array([ids.index(d) for d in h.receiver.tolist()])
        si = np.array([ids.index(d) for d in h.sender.tolist()])
        near = np.linalg.norm(p[ri] - p[si], axis=1) < w.state_channel.reach_m - 3.0
        assert near.sum() > 10
        ages[loss] = (w.time - h.heard_s)[near]
    # lossless: every near neighbour heard within one state period (+ delay, one step)
    assert ages[0.0].max() <= 0.1 + 0.02 + 0.02 + 1e-9
    assert ages[0.5].max() > 0.14  # lossy: some state is several periods old


def test_scenario_network_state_and_range_keys() -> None:
    doc = _world_doc(state="medium", range_m=250.0)
    s = parse_scenario(doc, origin="t")
    assert s.network.state == "medium" and s.network.range_m == 250.0
    assert parse_scenario(_world_doc(), origin="t").network.range_m is None
    for bad in ({"state": "psychic"}, {"range_m": 0.0}, {"range_m": "far"}, {"events": "often"}):
        with pytest.raises(ScenarioError):
            parse_scenario(_world_doc(**bad), origin="t")


def test_protocol_converges_within_a_radio_range_covering_two_hops() -> None:
    doc = _world_doc(range_m=45.0)
    doc["events"] = []
    doc["run"]["duration_s"] = 15.0
    w = World(parse_scenario(doc, origin="t"), record=False)
    s = w.run().summary
    assert s["slots_distinct"]


def test_realtime_factor_covers_the_whole_run() -> None:
    doc = _world_doc(state="medium")
    doc["events"] = []
    doc["run"]["duration_s"] = 2.0
    w = World(parse_scenario(doc, origin="t"), record=False)
    w.run(until_s=1.0)
    first = w.wall_s
    s = w.run().summary
    assert w.wall_s > first > 0.0
    assert s["realtime_factor"] == pytest.approx(w.time / w.wall_s)
    assert w.time == pytest.approx(2.0)


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_polling_at_the_control_step_gives_the_exact_loop_s_allocation(seed: int) -> None:
    """``[network] events = "step"`` (cores poll once per control step) against the exact
    event loop (every arrival and deadline at its own instant): the same slot for every
    drone and the same fleet size, and message counts within the noise of the streams."""
    out = {}
    for events in ("exact", "step"):
        doc = _world_doc(events=events)
        doc["run"]["seed"] = seed
        doc["run"]["duration_s"] = 18.0  # re-converged after the join at 8 s
        w = World(parse_scenario(doc, origin="t"), record=False)
        s = w.run().summary
        assert s["slots_distinct"] and s["collisions"] == 0
        slots = dict(zip(w.fleet.ids.tolist(), w._slots.tolist(), strict=True))
        out[events] = (slots, set(w._sizes.tolist()), s["messages"])
    first = {d: k for d, k in out["exact"][0].items() if d < 14}  # the initial cohort
    assert {d: k for d, k in out["step"][0].items() if d < 14} == first
    # the two joiners take the last two slots; which one ranks first is a race
    assert sorted(out["step"][0].values()) == sorted(out["exact"][0].values())
    assert out["step"][1] == out["exact"][1]
    assert abs(out["step"][2] - out["exact"][2]) <= 0.1 * out["exact"][2]


def test_a_ring_beyond_the_relayed_hops_warns() -> None:
    """The relay benchmark's ring (40 drones on a 300 m circle, range 120 m: two
    neighbours heard per side, 10 hops across) is within the default 32 hops; with
    ``relay_hops = 8`` its views split (measured: N = 39 and 40 mixed from 80 s, seed 2),
    and the scenario says so beforehand; slots farther apart than the range warn too."""
    from encircle.sim.scenario import scenario_warnings

    def warnings(drones: int, range_m: float, **protocol: int) -> list[str]:
        doc: dict[str, Any] = {
            "shape": {"kind": "circle", "scale_m": 300.0},
            "fleet": {"drones": drones, "takeoff": "grid", "spacing_m": 3.0},
            "network": {"loss": 0.2, "range_m": range_m},
            "run": {"duration_s": 10.0},
        }
        if protocol:
            doc["protocol"] = protocol
        return [w for w in scenario_warnings(parse_scenario(doc, origin="t")) if "range_m" in w]

    assert warnings(40, 120.0) == []
    (split,) = warnings(40, 120.0, relay_hops=8)
    assert "about 10 hops across" in split and "relay_hops = 8" in split
    (far,) = warnings(40, 30.0)
    assert "47 m apart" in far
    (cut,) = warnings(400, 12.0)  # 400 drones, 4.7 m apart: what one BEAT carries
    assert "what one BEAT of 400 carries" in cut


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_state_channel_reused_table_buffers_hold_what_fresh_ones_would(seed: int) -> None:
    """A new Verlet list reuses the buffers of the table before the last one: a moving
    fleet's tables and candidate sets are what fresh (zeroed) arrays give, though the
    reused rows held other pairs' values (and unheard rows are read: the common reach
    takes the largest speed of every row)."""
    rng = np.random.default_rng(seed)
    n = 12
    ids = np.arange(n, dtype=np.int64)
    pos = rng.uniform(-6.0, 6.0, (n, 3))
    vel = rng.uniform(-4.0, 4.0, (n, 3))
    slot, size = np.arange(n), np.full(n, n)
    cfg = NetworkConfig(loss=0.3, delay_s=(0.001, 0.03))
    reused = StateChannel(cfg, seed, reach_m=6.0, skin_m=1.0)
    fresh = StateChannel(cfg, seed, reach_m=6.0, skin_m=1.0)

    def new_table(m: int) -> tuple[Any, Any]:
        return np.zeros((m, 8)), np.full(m, -np.inf)

    fresh._new_table = new_table  # type: ignore[method-assign]
    buffers: list[Any] = []  # the table's buffers at each new list
    for step in range(60):
        now = 0.02 * step
        pos = pos + vel * 0.02
        vel = np.where(np.abs(pos) > 8.0, -vel, vel)
        sending = rng.random(n) < 0.5
        for ch in (reused, fresh):
            ch.send(now, ids, pos, sending, pos, vel, slot, size)
            ch.receive(now)
        if not buffers or buffers[-1] is not reused._table_buffers:
            buffers.append(reused._table_buffers)
        for a, b in zip(reused.table(), fresh.table(), strict=True):
            assert np.array_equal(a, b)
        radii = (4.0, 2.0, 1.0, 0.25)
        got = reused.near(now, 0.5, ids, pos, radii)
        want = fresh.near(now, 0.5, ids, pos, radii)
        for a, b in zip(got, want, strict=True):
            assert np.array_equal(a, b)
    # lists were rebuilt into the buffers of the list before last
    assert any(b is a for a, b in zip(buffers, buffers[2:], strict=False))
