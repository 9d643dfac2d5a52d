"""Both drivers record `packets/dropped_per_s` as the deliveries the radio lost, never the pairs out of range."""

from __future__ import annotations

import numpy as np

from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.drivers.live.launcher import packet_rates
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script


def test_the_lockstep_counts_lost_deliveries_as_dropped_and_pairs_out_of_range_as_nothing():
    # Five robots on a line 0.9 m apart with a 1 m range: each hears its one or two neighbours only.
    tree = {"run": {"robots": 5, "duration": 3.0, "rate": 10.0, "seed": 3},
            "world": {"layout": "explicit", "positions": [[0.9 * i, 0.0, 0.0] for i in range(5)]},
            "link": {"loss": 0.3}}
    sim = LockstepSim(Script.load(SCRIPTS.path("gossip")), validate(tree), Recorder(events_to=None))
    summary = sim.run(progress=False)
    _, dropped = sim.recorder.series("packets/dropped_per_s")
    assert summary["packets_dropped_range"] > summary["packets_dropped_loss"] > 0
    assert np.sum(dropped) / 10.0 == summary["packets_dropped_loss"]


def test_the_launcher_takes_the_same_rates_from_the_hubs_counters():
    rates = packet_rates({"delivered": 50.0, "dropped_loss": 5.0, "dropped_range": 400.0, "malformed": 1.0, "spoofed": 2.0})
    assert rates == {"packets/delivered_per_s": 50.0, "packets/dropped_per_s": 5.0, "packets/rejected_per_s": 3.0}
