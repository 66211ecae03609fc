"""One hand-written sample of every message kind (shared by the protocol tests)."""

from __future__ import annotations

from dpdp.protocol.channel import ChannelParams, LinkParams
from dpdp.protocol.messages import (
    AuctionEnd,
    Bids,
    Capture,
    EpisodeEnd,
    EpisodeStart,
    Hello,
    Leave,
    Observation,
    RoundDone,
    SharedObservation,
    Welcome,
)

SAMPLES = {
    "hello": Hello(
        defender_id=3, observation_mode="partial", model_digest="sha256:ab12", config_digest="cfg:9f", pid=4242
    ),
    "welcome": Welcome(defender_id=3, accepted=True, reason=""),
    "episode_start": EpisodeStart(
        run_id="run-7",
        episode=2,
        seed=12345,
        config_digest="cfg:9f",
        n_defenders=4,
        n_segments=36,
        defender_speed=0.5,
        tick_s=0.05,
        channel=ChannelParams(
            loss=0.1,
            latency_kind="uniform",
            latency_rounds=2,
            latency_ms=10.0,
            latency_ms_max=50.0,
            per_link={"1->0": LinkParams(loss=1.0)},
        ),
        max_cbba_rounds=20,
        timing_mode="lockstep",
        alive=(0, 1, 3),
    ),
    "observation": Observation(
        episode=2,
        tick=7,
        time_s=0.35,
        defender_id=1,
        own_angle=0.95,
        own_segment=5,
        defenders=((0, 2), (3, 9)),
        intruders=((11, 6, 1.25), (4, 3, 0.5)),
        auction_ids=(2, 4, 11),
        alive=(0, 1, 3),
    ),
    "shared_observation": SharedObservation(sender=1, episode=2, tick=7, angle=0.5, intruders=((11, 6, 1.25),)),
    "bids": Bids(
        sender=1,
        episode=2,
        tick=7,
        round=3,
        task_ids=(4, 11),
        y=(0.75, 0.5),
        z=(1, -1),
        s_agents=(0, 1, 3),
        s_times=(2.0, 3.0, 1.0),
        changed=True,
    ),
    "round_done": RoundDone(sender=1, episode=2, tick=7, round=3, changed=False, path=(11, 4)),
    "auction_end": AuctionEnd(episode=2, tick=7, round=4),
    "capture": Capture(episode=2, tick=9, time_s=0.45, intruder_id=11, defender_id=1),
    "episode_end": EpisodeEnd(episode=2, captured=3, total=4, success_percent=75.0, record_digest="rec:77"),
    "leave": Leave(role="defender", sender=1, reason="shutdown"),
}
