"""The seeded broadcast medium: determinism, loss, FIFO, duplication, partitions, crashes."""

from __future__ import annotations

import pytest

from encircle.sim.network import BroadcastMedium, NetworkConfig, NetworkError


def _medium(n: int, seed: int = 1, **kw: object) -> BroadcastMedium:
    m = BroadcastMedium(NetworkConfig(**kw), seed=seed)  # type: ignore[arg-type]
    for i in range(n):
        m.add_node(i)
    return m


def _drain(m: BroadcastMedium) -> list[tuple[float, object, bytes]]:
    out = []
    while True:
        t = m.next_time
        if t is None:
            return out
        out.extend((d.time, d.receiver, d.payload) for d in m.pop_due(t))


def test_broadcast_reaches_everyone_but_sender_in_time_order() -> None:
    m = _medium(5)
    m.broadcast(0, b"x", 1.0)
    got = _drain(m)
    assert sorted(r for _, r, _ in got) == [1, 2, 3, 4]
    times = [t for t, _, _ in got]
    assert times == sorted(times)
    assert all(1.001 <= t <= 1.020 for t in times)
    assert m.stats.sent == 1 and m.stats.delivered == 4 and m.stats.bytes_sent == 1


def test_deterministic_for_a_seed_and_different_across_seeds() -> None:
    def trace(seed: int) -> list[tuple[float, object, bytes]]:
        m = _medium(10, seed=seed, loss=0.3, duplicate=0.2, reorder=True)
        for k in range(20):
            m.broadcast(k % 10, bytes([k]), 0.01 * k)
        return _drain(m)

    assert trace(7) == trace(7)
    assert trace(7) != trace(8)


def test_loss_rate_is_per_receiver() -> None:
    m = _medium(101, loss=0.4)
    for k in range(100):
        m.broadcast(0, b"p", float(k))
    delivered = len(_drain(m))
    assert abs(delivered / 10000 - 0.6) < 0.03
    assert m.stats.dropped == 10000 - delivered


def test_fifo_per_pair_without_reorder() -> None:
    m = _medium(3, delay_s=(0.0, 0.05))
    for k in range(50):
        m.broadcast(0, bytes([k]), 0.001 * k)
    got = _drain(m)
    for r in (1, 2):
        seq = [p[0] for _, rr, p in got if rr == r]
        assert seq == list(range(50))


def test_reorder_lets_later_broadcasts_overtake() -> None:
    m = _medium(2, reorder=True, delay_s=(0.0, 0.05))
    for k in range(200):
        m.broadcast(0, bytes([k % 256]), 0.001 * k)
    seq = [p[0] for _, _, p in _drain(m)]
    assert seq != sorted(seq)


def test_duplicates_are_delivered_twice() -> None:
    m = _medium(2, duplicate=1.0)
    m.broadcast(0, b"d", 0.0)
    assert [p for _, _, p in _drain(m)] == [b"d", b"d"]
    assert m.stats.duplicated == 1


def test_partition_then_heal() -> None:
    m = _medium(4)
    m.partition([[0, 1], [2, 3]], until=5.0)
    m.broadcast(0, b"a", 1.0)
    assert sorted(r for _, r, _ in _drain(m)) == [1]
    m.broadcast(0, b"b", 5.0)
    assert sorted(r for _, r, _ in _drain(m)) == [1, 2, 3]


def test_crash_stops_sending_and_receiving() -> None:
    m = _medium(3)
    m.broadcast(0, b"in flight", 0.0)
    m.crash(1)
    m.broadcast(1, b"ghost", 0.0)
    got = _drain(m)
    assert [(r, p) for _, r, p in got] == [(2, b"in flight")]
    assert not m.is_live(1)


def test_total_order_delivers_in_send_order_across_senders() -> None:
    m = _medium(4, total_order=True, delay_s=(0.0, 0.05))
    for k in range(60):
        m.broadcast(k % 3, bytes([k]), 0.001 * k)
    seq = [p[0] for _, r, p in _drain(m) if r == 3]
    assert seq == sorted(seq)


@pytest.mark.parametrize(
    "kw", [{"loss": -0.1}, {"loss": 1.5}, {"duplicate": 2.0}, {"delay_s": (0.5, 0.1)}]
)
def test_bad_config(kw: dict[str, object]) -> None:
    with pytest.raises(NetworkError):
        NetworkConfig(**kw)  # type: ignore[arg-type]


def test_unknown_node() -> None:
    m = _medium(1)
    with pytest.raises(NetworkError):
        m.broadcast(9, b"", 0.0)
