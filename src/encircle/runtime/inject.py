"""Hostile datagrams for fault-injection runs (tests and benchmarks).

Every kind must be rejected by :class:`~encircle.runtime.security.Authenticator`:

* ``forged``    - well-formed envelopes around valid protocol messages that carry the
  fleet's key id (copied from a captured datagram, as an attacker would) but are sealed
  with a key that is not the fleet key;
* ``replayed``  - genuine datagrams captured from the group, sent again;
* ``truncated`` - genuine datagrams with their last bytes cut off;
* ``tampered``  - genuine datagrams with one payload bit flipped;
* ``garbage``   - random bytes of random length.
"""

from __future__ import annotations

import random
import time
from collections.abc import Sequence

from encircle.protocol import StateMessage, encode
from encircle.runtime.security import (
    HEADER_SIZE,
    KEY_ID_OFFSET,
    KEY_ID_SIZE,
    derive_datagram_key,
    seal_envelope,
)

KINDS = ("forged", "replayed", "truncated", "tampered", "garbage")


def attack_datagrams(
    captured: Sequence[bytes], rng: random.Random, per_kind: int = 20
) -> dict[str, list[bytes]]:
    """``per_kind`` hostile datagrams of each kind in :data:`KINDS` (needs captures)."""
    if not captured:
        raise ValueError("need at least one captured genuine datagram")
    wrong_mac = derive_datagram_key(bytes(rng.getrandbits(8) for _ in range(32)))
    nonce = bytes(rng.getrandbits(8) for _ in range(8))
    out: dict[str, list[bytes]] = {k: [] for k in KINDS}
    for counter in range(1, per_kind + 1):
        genuine = rng.choice(list(captured))
        key_id = genuine[KEY_ID_OFFSET : KEY_ID_OFFSET + KEY_ID_SIZE]
        fake = StateMessage((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0, 1)  # "I am at C, slot 0"
        ts_us = int(time.time() * 1e6)
        out["forged"].append(seal_envelope(wrong_mac, key_id, nonce, ts_us, counter, encode(fake)))
        out["replayed"].append(genuine)
        out["truncated"].append(genuine[: rng.randrange(0, len(genuine))])
        flipped = bytearray(genuine)
        i = rng.randrange(HEADER_SIZE, len(flipped))
        flipped[i] ^= 1 << rng.randrange(8)
        out["tampered"].append(bytes(flipped))
        out["garbage"].append(bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 300))))
    return out
