"""With the ambient of the engine's own parameters, the simulator is bit for bit main's.

Ambient pressure and temperature became time profiles (issue 19). The claim checked here: a
run that gives no ambient profile (or a constant one equal to the engine's
``ambient_pressure_bar`` / ``ambient_temperature_k``) produces exactly the numbers it produced
before. The digests are sha256 of the float64 bytes, recorded with the code of main (4e9f0dc,
before ambient profiles) on this machine's x86-64 numpy by the recipe of :func:`_digests`:
the batch simulator's frame traces, the single-engine simulation's measurements and states,
the steady states, the payloads of the two sensor frames the broadcaster sent (0x120, 0x121;
the new ambient frame is not part of main's bus), and three data sets (X, labels, times and
the meta JSON; recorded with a ``git archive`` of 4e9f0dc on the path).
"""

from __future__ import annotations

import hashlib
import json
import uuid
from typing import Any

import can
import numpy as np
import pytest

from simulator import model
from simulator.batch import EngineRun
from simulator.broadcast import SensorBroadcaster
from simulator.datasets import build_dataset
from simulator.faults import parse_fault
from simulator.frame_traces import simulate_frames
from simulator.modes import parse_mode
from simulator.params import DEFAULT_PARAMETERS
from simulator.simulation import Measurement
from tests.simulator.test_batch import _single as single_simulation
from tests.simulator.test_batch import _varied_runs

P = DEFAULT_PARAMETERS

MAIN_DIGESTS = {
    "frames": "e2fc6731643099fad7953ac95ff26c084d7c5925b00d0a072723e3aae04ea3f8",
    "single": "5695e72ad348ef4f8dce465cf3f23a1a1e1e8914f4d3fc6c0076548ae048e4a2",
    "steady": "0c88f57ee1779e3ca34d4506605647fbc1eeadfed17209784770707f2d24b462",
    "payloads": "acae5c546a199ae7e3c561495566230c26007d8a40d1eec078c2879344775190",
    "datasets": "4fde4716dcf447ac9b65c2e8c294d6f3282536ddb89eced85ecd1d6d5973e14d",
}


def _runs() -> list[EngineRun]:
    """Every kind of input, fault and engine variation (test_batch's varied runs), and the
    engine's own ambient off sea level (how issue 19 first tried altitude)."""
    return [
        *_varied_runs(),
        EngineRun(
            params=P.model_copy(
                update={"ambient_pressure_bar": 0.80, "ambient_temperature_k": 268.0}
            ),
            mode=parse_mode("pid:sine:2.4:3.2:8"),
            faults=(parse_fault("egr-50-closed@2"),),
            noise_fraction=0.02,
            seed=5,
        ),
        EngineRun(
            params=P.model_copy(update={"ambient_temperature_k": 313.0}),
            mode=parse_mode("step:25:35@1.5"),
            noise_fraction=0.02,
            seed=6,
        ),
    ]


def _digest(arrays: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def _frames() -> str:
    traces = simulate_frames(_runs(), 6.0, fault_magnitudes=True, true_values=True)
    arrays = [traces.tick_times_s]
    for column in Measurement.COLUMNS:  # main's four columns, in main's order
        arrays += [traces.times_s[column], traces.values[column]]
    arrays += [traces.fault_family, traces.fault_size_percent]
    arrays += [traces.magnitudes[f] for f in sorted(traces.magnitudes, key=lambda f: f.value)]
    assert traces.true_values is not None
    arrays.append(traces.true_values)
    return _digest(arrays)


def _single() -> str:
    arrays = []
    for run in _runs():
        sim = single_simulation(run)
        arrays.append(sim.sample(np.arange(1, 401) * 0.01))
        # off the 10 ms grid too: a component fault onset cuts a step
        sim.add_fault(parse_fault("leak:0.07@4.0025"))
        arrays.append(sim.sample([4.0031, 4.5, 5.25]))
        s = sim.state
        flows = sim.flows()
        arrays.append(
            np.array(
                [
                    s.manifold_pressure_bar,
                    s.manifold_temperature_k,
                    s.engine_speed_krpm,
                    sim.throttle_deg,
                    flows.throttle_kg_s,
                    flows.egr_kg_s,
                    flows.leak_kg_s,
                    flows.port_kg_s,
                ]
            )
        )
    return _digest(arrays)


def _steady() -> str:
    values = []
    engines = [P, P.aged(0.02), P.model_copy(update={"ambient_pressure_bar": 0.9})]
    for params in engines:
        for angle in (12.0, 20.0, 30.0, 40.0, 60.0):
            ss = model.steady_state(params, angle, leak_fraction=0.05, load_factor=1.1)
            s = ss.state
            values += [s.manifold_pressure_bar, s.manifold_temperature_k, s.engine_speed_krpm]
            values += [ss.flows.throttle_kg_s, ss.flows.port_kg_s]
        ss = model.steady_throttle_for_speed(params, 3.1, egr_closed_fraction=0.5)
        values += [ss.throttle_deg, ss.state.manifold_pressure_bar, ss.state.engine_speed_krpm]
        values.append(model.mixing_temperature_k(params, 0.25))
        values.append(model.pumping_power_kw(params, 0.6, 3.0))
        values.append(model.throttle_flow_kg_s(params, 33.0, 0.7))
    return _digest([np.array(values)])


def _payloads() -> str:
    run = _runs()[1]
    channel = f"digest-{uuid.uuid4()}"
    with can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as sender:
        broadcaster = SensorBroadcaster(sender, single_simulation(run), speed=float("inf"))
        sent: list[can.Message] = []
        while broadcaster.next_tick_s <= 3.0 + 1e-9:
            sent += broadcaster.step()
    kept = [m for m in sent if m.arbitration_id in (0x120, 0x121)]
    stamps = np.array([m.timestamp for m in kept])
    ids = np.array([m.arbitration_id for m in kept], dtype=np.float64)
    data = np.frombuffer(b"".join(bytes(m.data) for m in kept), dtype=np.uint8)
    return _digest([stamps, ids, data.astype(np.float64)])


def _datasets() -> str:
    h = hashlib.sha256()
    builds: list[tuple[str, dict[str, Any]]] = [
        ("sec5", {"seed": 3, "set_ids": [7], "states": [0, 4, 16]}),
        ("ref-sine", {"seed": 2, "states": [0, 6, 13]}),
        ("aged", {"seed": 1, "noise": 0.0, "states": [2]}),
    ]
    for name, options in builds:
        d = build_dataset(name, **options)
        for a in (d.X, d.state, d.set_id, d.t_s):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        h.update(json.dumps(d.meta, sort_keys=True).encode())
    return h.hexdigest()


RECIPES = {
    "frames": _frames,
    "single": _single,
    "steady": _steady,
    "payloads": _payloads,
    "datasets": _datasets,
}


@pytest.mark.parametrize("part", sorted(MAIN_DIGESTS))
def test_outputs_at_the_engines_own_ambient_are_bit_for_bit_mains(part: str) -> None:
    assert RECIPES[part]() == MAIN_DIGESTS[part]


if __name__ == "__main__":  # print the digests (how MAIN_DIGESTS was recorded)
    for name, recipe in RECIPES.items():
        print(f'    "{name}": "{recipe()}",')
