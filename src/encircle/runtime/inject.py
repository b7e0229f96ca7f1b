"""Hostile datagrams for fault-injection runs (tests and benchmarks).

Every kind must be rejected by :class:`~encircle.runtime.security.Authenticator`:

* ``forged``    - well-formed envelopes around valid protocol messages, sealed with a
  key that is not the fleet key;
* ``replayed``  - genuine datagrams captured from the group, sent again;
* ``truncated`` - genuine datagrams with their last bytes cut off;
* ``tampered``  - genuine datagrams with one payload bit flipped;
* ``garbage``   - random bytes of random length.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

from encircle.protocol import StateMessage, encode
from encircle.runtime.security import HEADER_SIZE, Authenticator

KINDS = ("forged", "replayed", "truncated", "tampered", "garbage")


def attack_datagrams(
    captured: Sequence[bytes], rng: random.Random, per_kind: int = 20
) -> dict[str, list[bytes]]:
    """``per_kind`` hostile datagrams of each kind in :data:`KINDS` (needs captures)."""
    if not captured:
        raise ValueError("need at least one captured genuine datagram")
    wrong = Authenticator(bytes(rng.getrandbits(8) for _ in range(32)))
    out: dict[str, list[bytes]] = {k: [] for k in KINDS}
    for _ in range(per_kind):
        fake = StateMessage((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0, 1)  # "I am at C, slot 0"
        out["forged"].append(wrong.seal(encode(fake)))
        genuine = rng.choice(list(captured))
        out["replayed"].append(genuine)
        out["truncated"].append(genuine[: rng.randrange(0, len(genuine))])
        flipped = bytearray(genuine)
        i = rng.randrange(HEADER_SIZE, len(flipped))
        flipped[i] ^= 1 << rng.randrange(8)
        out["tampered"].append(bytes(flipped))
        out["garbage"].append(bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 300))))
    return out
