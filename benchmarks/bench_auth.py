"""Benchmark of message authentication (protocol.auth): what one seal and one check cost.

Prints medians over several runs, in microseconds per call, on one core:

- sealing a 300-byte envelope on each kind of key of a 5-defender run (``world``: 5 tags,
  ``peer/<i>``: 4 computed, ``obs/<i>`` and ``to_world/<i>``: 1), and unsealing it;
- the primitives: keyed BLAKE2b-128 (what a tag is), HMAC-SHA256 (the MAC it replaced),
  and Ed25519 signing and verification with ``cryptography`` (the first design's seal).

Feeds the sealing rows of docs/benchmarks.md, "Messages". The cost of authentication on a
whole swarm episode is ``benchmarks/bench_swarm.py`` (a).

    python benchmarks/bench_auth.py
"""

from __future__ import annotations

import hmac
import os
import statistics
import sys
import time
from hashlib import blake2b
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey  # noqa: E402

from dpdp.protocol import keys  # noqa: E402
from dpdp.protocol.auth import Keyring, Member, Opener, Roster, Sealer, new_private_key, public_bytes  # noqa: E402

RUN, N, PAYLOAD, CALLS, RUNS = "bench-auth", 5, os.urandom(300), 20_000, 5


def per_call_us(fn, calls: int = CALLS) -> float:
    """Median over RUNS runs of the wall time of one call, us."""
    runs = []
    for _ in range(RUNS):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        runs.append((time.perf_counter() - t) / calls * 1e6)
    return statistics.median(runs)


def main() -> None:
    members = [Member("world", 0)] + [Member("defender", i) for i in range(N)]
    private = {m: new_private_key() for m in members}
    roster = Roster(RUN, public_bytes(private[members[0]]), tuple(public_bytes(private[m]) for m in members[1:]))
    ring = {m: Keyring.derive(m, private[m], roster) for m in members}
    world, d0, d1 = members[0], members[1], members[2]
    print(f"{N}-defender run, {len(PAYLOAD)}-byte envelope, one core; medians of {RUNS} runs of {CALLS} calls")
    for name, key, sender, receiver in [
        ("world", keys.world_key(RUN), world, d0),
        ("peer/0", keys.peer_key(RUN, 0), d0, d1),
        ("obs/1", keys.obs_key(RUN, 1), world, d1),
        ("to_world/0", keys.to_world_key(RUN, 0), d0, world),
    ]:
        sealer = Sealer(ring[sender], 1)
        seal = per_call_us(lambda: sealer.seal(key, PAYLOAD))
        fresh = Sealer(ring[sender], 1_000_000)
        frames = iter([fresh.seal(key, PAYLOAD) for _ in range(CALLS * RUNS)])
        opener = Opener(ring[receiver])
        unseal = per_call_us(lambda: opener.unseal(key, next(frames)))
        print(f"  {name:<11} seal {seal:5.2f} us   unseal {unseal:5.2f} us   frame {len(sealer.seal(key, PAYLOAD))} B")
    k, m = os.urandom(32), os.urandom(350)
    print(
        f"  keyed BLAKE2b-128, 350 B: {per_call_us(lambda: blake2b(m, key=k, digest_size=16).digest()):.2f} us; "
        f"HMAC-SHA256: {per_call_us(lambda: hmac.digest(k, m, 'sha256')):.2f} us"
    )
    sk = Ed25519PrivateKey.generate()
    pk, sig = sk.public_key(), sk.sign(m)
    print(
        f"  Ed25519 (cryptography), 350 B: sign {per_call_us(lambda: sk.sign(m), 2000):.1f} us, "
        f"verify {per_call_us(lambda: pk.verify(sig, m), 2000):.1f} us"
    )


if __name__ == "__main__":
    main()
