"""The avoidance rows kept between steps (encircle.sim.heard.HeardRows) hold every heard
entry an exact pass would select, with the same values, at every step."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from encircle.control.avoidance import extrapolated
from encircle.sim.heard import INERT_M, HeardRows
from encircle.sim.network import NetworkConfig, StateChannel

RADIUS, GUARD, TIMEOUT = 11.0, 2.5, 0.6


def _targets(
    epochs: NDArray[np.int64], slots: NDArray[np.int64], sizes: NDArray[np.int64]
) -> NDArray[np.float64]:
    """A stand-in for the world's slot targets: a point per (epoch, slot, size)."""
    out = np.stack([slots * 10.0 + epochs, sizes * 1.0, -5.0 + 0 * slots], axis=1)
    return np.where((slots >= 0)[:, None], out, np.nan)


def _exact(
    ch: StateChannel,
    now: float,
    ids: NDArray[np.int64],
    own: NDArray[np.float64],
    extrapolate_s: float,
) -> tuple[
    NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]
]:
    """The exact selection at ``now``: every entry heard within the timeout whose
    (dead-reckoned) position is within RADIUS of its receiver; (table rows, receiver
    rows, the positions in those within GUARD, the rows' positions, their values as
    heard (K, 8))."""
    table, recv, _, h, heard_t = ch.near(now, TIMEOUT, ids, own, (1e6, 0.0, 0.0, 0.0))
    p = extrapolated(h[:, :3], h[:, 3:6], now - heard_t, extrapolate_s)
    d = np.linalg.norm(p - own[recv], axis=1)
    keep = d <= RADIUS
    inner = np.flatnonzero(d[keep] <= GUARD)
    return table[keep], recv[keep], inner, p[keep], h[keep]


def _run(
    seed: int,
    drones: int,
    steps: int,
    loss: float,
    speed: float,
    leave_at: int,
    every: int = 7,
    extrapolate_s: float = 0.0,
    gone: int = 1,
) -> tuple[int, int]:
    rng = np.random.default_rng(seed)
    ids = np.arange(drones, dtype=np.int64) * 3 + 1
    pos = np.column_stack(
        [rng.uniform(0, 30, drones), rng.uniform(0, 30, drones), -5.0 * np.ones(drones)]
    )
    vel = rng.normal(0, speed, (drones, 3)) * [1, 1, 0.1]
    slots = rng.integers(-1, drones, drones)
    sizes = np.full(drones, drones, dtype=np.int64)
    epochs = np.zeros(drones, dtype=np.int64)
    ch = StateChannel(NetworkConfig(loss=loss, delay_s=(0.001, 0.03)), seed, reach_m=16.0)
    heard = HeardRows(
        ch, RADIUS, GUARD, TIMEOUT, margin_m=2.0, every=every, extrapolate_s=extrapolate_s
    )
    checked = 0
    dt = 0.02
    for step in range(steps):
        now = step * dt
        if step == leave_at and ids.size > 1:  # drones leave silently; another changes slot
            # one: the second row; more: the first ``gone`` rows (all of them, or all but one)
            keep = np.arange(ids.size) != 1 if gone == 1 else np.arange(ids.size) >= gone
            ids, pos, vel = ids[keep], pos[keep], vel[keep]
            slots, sizes, epochs = slots[keep], sizes[keep] - 1, epochs[keep]
            if ids.size:
                slots[0] = (slots[0] + 1) % ids.size
        if step == steps // 2:
            epochs = epochs.copy()
            epochs[::2] = 1  # some drones change pose epoch
        pos = pos + vel * dt
        vel = vel + rng.normal(0, speed * 0.2, vel.shape) * [1, 1, 0]
        own = pos + rng.normal(0, 0.1, pos.shape)  # measured
        sending = (step + ids) % 5 == 0
        sending[: ids.size // 3] &= step < 20  # some fall silent: their entries age
        ch.send(now, ids, pos, sending, own, vel, slots, sizes)
        ch.receive(now)
        if step % 11 == 0:
            ch.purge(now, TIMEOUT)
        prio = np.zeros((ids.size, 3))
        p, v, t, pairs, guard = heard.update(now, ids, own, vel, prio, epochs, _targets)
        n = ids.size
        assert np.array_equal(p[:n], own) and np.array_equal(v[:n], vel)
        assert np.array_equal(pairs[:, 1], n + np.arange(len(pairs)))
        # the exact selection of this step
        table, recv, inner, hp, h = _exact(ch, now, ids, own, extrapolate_s)
        hv, hs, hz = h[:, 3:6], h[:, 6].astype(np.int64), h[:, 7].astype(np.int64)
        ht = _targets(epochs[recv], hs, hz)
        # every exact entry is in the set, with its values (keyed by table row)
        where = {int(r): k for k, r in enumerate(heard._table[: len(heard)].tolist())}
        for e in range(table.size):
            k = where[int(table[e])]
            assert pairs[k, 0] == recv[e]
            np.testing.assert_allclose(p[n + k], hp[e], rtol=0, atol=1e-9)
            assert np.array_equal(v[n + k], hv[e])
            assert np.array_equal(t[n + k], ht[e], equal_nan=True)
            checked += 1
        # the guard's candidates hold every exact guard entry
        gset = {tuple(x) for x in guard.tolist()}
        for e in inner.tolist():
            assert (int(recv[e]), n + where[int(table[e])]) in gset
        # every other entry of the set was heard within the timeout, or is inert
        expiry = heard._expiry[: len(heard)]
        inert = np.isinf(expiry)
        assert np.all(expiry[~inert] >= now)
        assert np.all(p[n:][inert] == INERT_M)
    return checked, heard.refreshes


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    drones=st.integers(3, 14),
    loss=st.sampled_from([0.0, 0.2, 0.6]),
    speed=st.sampled_from([0.5, 4.0, 9.0]),
    leave_at=st.integers(5, 80),
    every=st.sampled_from([7, 10_000]),  # 10 000: only motion and renumbering refresh
    extrapolate_s=st.sampled_from([0.0, 0.5]),
    gone=st.sampled_from([1, 1, -1, 0]),  # 0: every drone leaves, -1: all but one
)
def test_heard_rows_hold_every_exact_entry(
    seed: int,
    drones: int,
    loss: float,
    speed: float,
    leave_at: int,
    every: int,
    extrapolate_s: float,
    gone: int,
) -> None:
    """With or without dead reckoning of the heard entries (then the exact selection is
    on the dead-reckoned positions, and the rows hold them), and through a leave of one
    drone, of all but one, or of all (copies still in flight)."""
    left = {1: 1, -1: drones - 1, 0: drones}[gone]
    _run(seed, drones, 120, loss, speed, leave_at, every, extrapolate_s, left)


def test_heard_rows_check_something_and_refresh_rarely() -> None:
    """The property above is not vacuous, and the set is mostly kept between steps."""
    for extrapolate_s in (0.0, 0.5):
        checked, refreshes = _run(3, 14, 150, 0.2, 1.0, 60, extrapolate_s=extrapolate_s)
        assert checked > 500
        assert refreshes < 150 // 4


def test_a_receiver_flying_to_a_silent_neighbour_finds_it() -> None:
    """An entry no copy rewrites joins the set as its receiver flies towards it (the
    refresh on the receivers' motion): the receiver starts 14 m from where it last heard
    a silent neighbour and flies to 5 m of it."""
    ids = np.array([1, 2], dtype=np.int64)
    pos = np.array([[0.0, 0.0, -5.0], [14.0, 0.0, -5.0]])
    zero2 = np.zeros(2, dtype=np.int64)
    ch = StateChannel(NetworkConfig(delay_s=(0.001, 0.002)), 0, reach_m=16.0)
    heard = HeardRows(ch, RADIUS, GUARD, 3.0, margin_m=2.0, every=10_000)
    found = False
    for step in range(60):
        now = step * 0.02
        send = np.array([False, step == 0])  # drone 2 sends once, then falls silent
        ch.send(now, ids, pos, send, pos, np.zeros((2, 3)), zero2, zero2 + 2)
        ch.receive(now)
        _, _, _, pairs, _ = heard.update(
            now, ids, pos, np.zeros((2, 3)), np.zeros((2, 3)), zero2, _targets
        )
        exact = ch.near(now, 3.0, ids, pos, (RADIUS, 0.0, 0.0, 0.0))[0]
        assert set(exact.tolist()) <= set(heard._table[: len(heard)].tolist())
        assert len(pairs) == len(heard)
        found |= exact.size > 0
        pos = pos + np.array([[0.15, 0.0, 0.0], [0.0, 0.0, 0.0]])  # 7.5 m/s towards it
    assert found and heard.refreshes > 3


@pytest.mark.parametrize("left", [[1], [1, 2]])
def test_a_copy_in_flight_when_the_fleet_shrinks_below_two_is_filed_by_the_new_rows(
    left: list[int],
) -> None:
    """Drone 1 sends, then leaves (crashes) before its copy arrives: the fleet is drone 2
    alone (or, after drone 2 too, nobody), and the copy's arrival must not be filed
    under the rows of the old fleet (it used to be, and the rows then indexed past the
    fleet: a scenario whose batteries emptied at once crashed the simulator)."""
    ids = np.array([1, 2], dtype=np.int64)
    pos = np.array([[0.0, 0.0, -5.0], [3.0, 0.0, -5.0]])
    zero = np.zeros(2, dtype=np.int64)
    ch = StateChannel(NetworkConfig(delay_s=(0.05, 0.06)), 0, reach_m=16.0)
    heard = HeardRows(ch, RADIUS, GUARD, 3.0, margin_m=2.0)
    for step in range(10):
        now = step * 0.02
        if step == 1:  # the copy of step 0 is in flight until 0.05-0.06 s
            keep = ~np.isin(ids, left)
            ids, pos, zero = ids[keep], pos[keep], zero[keep]
        n = ids.size
        ch.send(now, ids, pos, np.full(n, step == 0), pos, np.zeros((n, 3)), zero, zero + 2)
        ch.receive(now)
        p, _, _, pairs, guard = heard.update(
            now, ids, pos, np.zeros((n, 3)), np.zeros((n, 3)), zero, _targets
        )
        assert np.all(pairs[:, 0] < n) and np.all(guard[:, 0] < n)
        assert len(p) == n + len(pairs)
    assert ch.stats.delivered >= 1  # the copies of step 0 did arrive after the leave
