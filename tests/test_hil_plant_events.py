"""Events on the USV plant's tunable parameters: a thruster that loses force, a current that grows."""
from __future__ import annotations

import numpy as np

from orchestrator.runner import hil_hooks
from orchestrator.sim.hooks import Observer
from orchestrator.sim.master import Master
from orchestrator.bind import check_scenario
from orchestrator.spec.scenario import parse_scenario


class PlantRows(Observer):
    def __init__(self):
        self.rows = []

    def after_step(self, t, step_index, system, step_wall_times):
        self.rows.append((t, system.get("plant", "u"), system.get("plant", "tau_dv")))


def run_plant_alone(events):
    plant = {"name": "plant", "fmu": "USVPlant", "parameters": {"tau_u": 40.0, "tau_r": 0.0}}
    sc = parse_scenario({"name": "plant_alone", "connections": [], "fmus": [plant],
                         "experiment": {"stop_time": 3.0, "step_size": 0.1}, "events": events})
    resolved = check_scenario(sc)
    rows = PlantRows()
    Master(sc, resolved, hil_hooks(sc, resolved).manipulators, [rows]).run()
    return np.array(rows.rows).T


def test_thrust_loss_and_growing_current_act_at_exactly_their_time():
    t, u0, dv0 = run_plant_alone([])
    t1, u1, dv1 = run_plant_alone([{"time": 1.0, "set": "plant.tau_u_max", "value": 10.0},
                                   {"time": 2.0, "set": "plant.dist_v_bias", "value": 2.5}])
    np.testing.assert_array_equal(t, t1)
    before = t <= 1.0 + 1e-9
    np.testing.assert_array_equal(u1[before], u0[before])  # nothing changes until the event
    assert np.all(u1[~before] < u0[~before])  # from t = 1 s the surge force is 10 N, not 40 N
    assert np.all(dv0 == 0.0)
    # rows are recorded at the end of each step: the event at 2.0 s acts on the step from 2.0 s
    assert np.all(dv1[t < 2.0 + 1e-9] == 0.0) and np.all(dv1[t > 2.0 + 1e-9] == 2.5)
