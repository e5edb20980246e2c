"""The paper's experiments (Sec. 5.3 and 6) as data: scenarios, networks, and running them.

A *scenario* names its training data, its test data and the networks to compare. Every
network is trained off-line (``RBFClassifier.fit``: k-means centres, P-nearest widths, least
squares weights) and then run on-line over the test sequence, one sample at a time, through
``service.classifier.online.OnlineClassifier`` (Fig. 4), once per residual window M (eq. 10)
with the threshold r_t (eq. 11). The ways of running a network (``Learning``):

- ``FIXED``: no adaptation (the paper's non-adaptive classifier);
- ``ADAPTIVE``: the paper's Fig. 4 -- after every sample the widths (eq. 9, 12) and weights
  (RLS) adapt toward the one-hot target of the state the classifier itself decided;
- ``GATED``: the service's defaults, which learn only from a sample whose decided output
  reaches r_t and which lies near the trained region (``confident_learning``,
  ``novelty_factor``); a departure from the paper (docs/results.md);
- ``ORACLE``: a diagnostic, not the paper's method -- decide without adapting, then adapt
  toward the *true* state's target. It bounds what on-line adaptation could do here.

Test sequences are stored data sets in their stored order: the 17 Table 1 states one after
another, a block of samples per state (Fig. 5's X_o order), each block from its own run of
the engine started at that state's steady state. The on-line classifier sees the blocks in
that order and carries its adapted network and residual window from one block to the next.
"""

from __future__ import annotations

import copy
import enum
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from bench.metrics import Metrics, score
from dbc.states import STATES
from service.classifier.normalisation import SteadyStateNormaliser
from service.classifier.online import OnlineClassifier
from service.classifier.rbf import RBFClassifier
from simulator.datasets import TABLE2_STEPS, Dataset, build_dataset, get_spec
from simulator.modes import Constant, OperatingMode
from simulator.simulation import EngineSimulation

__all__ = [
    "CONSTANT_30",
    "DataRef",
    "ExperimentConfig",
    "Learning",
    "NetworkSpec",
    "Result",
    "Scenario",
    "paper_config",
    "quick_config",
    "run_experiments",
]

CONSTANT_30 = "const-30"
"""Sec. 5.3's third test set: the throttle held at 30 deg (not one of Table 2's sets)."""

SEC5_TEST_STEPS = ((26.0, 34.0), (34.0, 26.0))
SEC5_SAMPLE_S = 0.3
SEC5_SAMPLES_PER_STATE = 20
NOISE = 0.02  # Sec. 5.1
NO_NOVELTY_GATE = 1e12  # OnlineClassifier needs a finite factor; this one never triggers


def sec5_set(step: tuple[float, float]) -> int:
    """The set id of a Table 2 throttle step in the ``sec5`` data set."""
    return TABLE2_STEPS.index(step)


SEC5_TEST_SETS = tuple(sec5_set(s) for s in SEC5_TEST_STEPS)
SEC5_TRAIN_SETS = tuple(k for k in range(len(TABLE2_STEPS)) if k not in SEC5_TEST_SETS)


class Learning(enum.StrEnum):
    FIXED = "fixed"
    ADAPTIVE = "adaptive"
    GATED = "adaptive, service gates"
    ORACLE = "adaptive, true-state target (diagnostic)"


@dataclass(frozen=True)
class NetworkSpec:
    n_hidden: int
    learning: Learning
    source: str = ""  # where the paper states this network

    @property
    def label(self) -> str:
        return f"{self.learning.value} 4:{self.n_hidden}:17"


@dataclass(frozen=True)
class DataRef:
    """Some sets of a named data set (``simulator.datasets``, or ``CONSTANT_30``)."""

    dataset: str
    noise: float
    set_ids: tuple[int, ...] | None = None  # None: all its sets

    @property
    def label(self) -> str:
        if self.dataset == "sec5" and self.set_ids is not None:
            steps = ", ".join(
                f"{TABLE2_STEPS[k][0]:g}->{TABLE2_STEPS[k][1]:g}" for k in self.set_ids
            )
            what = (
                f"sec5 [{steps}]" if len(self.set_ids) <= 4 else f"sec5 ({len(self.set_ids)} sets)"
            )
        else:
            what = self.dataset
        return f"{what}, noise {self.noise:.0%}"


@dataclass(frozen=True)
class Scenario:
    key: str  # short id, used in file names
    section: str
    title: str
    train: DataRef
    test: DataRef
    networks: tuple[NetworkSpec, ...]
    paper: str  # what the paper reports for it
    figure: str = ""
    # The order of the state blocks in the test sequence; None: as stored (Table 1 order).
    order: tuple[int, ...] | None = None


@dataclass(frozen=True)
class ExperimentConfig:
    scenarios: tuple[Scenario, ...]
    seed: int = 0  # noise of the data sets and k-means++ seeding of the networks
    windows: tuple[int, ...] = (1, 3)  # M of eq. 10
    threshold: float = 0.5  # r_t of eq. 11
    name: str = "full"


@dataclass
class Result:
    """One network with one M on one scenario."""

    scenario: Scenario
    network: NetworkSpec
    window: int
    metrics: Metrics
    true_states: NDArray[np.int64]
    decided: NDArray[np.int64]
    outputs: NDArray[np.float64]  # (samples, 17) network outputs before each step's adaptation
    unknown: int  # samples flagged far from the trained region
    sample_s: float

    @property
    def largest_output_misclassification(self) -> float:
        """Misclassification had the state been the largest output (argmax), not eq. 10-11:
        what the residual rule costs."""
        return float(np.mean(np.argmax(self.outputs, axis=1) != self.true_states))


# ---- the paper's scenarios ------------------------------------------------------------------

_SEC5_PAPER = (
    "Fig. 6: fixed 4:60:17 'not able to classify the simulated faults to an acceptable "
    "level'. Fig. 7, 9: adaptive 4:60:17 'clearly classifies the faults' with a few peaks "
    "that may give false alarms at M = 1; with M >= 3 'the false alarm rate will be zero'. "
    "Fig. 8: fixed 4:150:17 improved 'but still has many misclassifications', not as good "
    "as adaptive. With 2 % noise: 'similar classification results'."
)


def _sec5_scenarios(
    noises: Sequence[float],
    train_sets: Sequence[int],
    tests: Sequence[str],
    small: int,
    large: int,
) -> list[Scenario]:
    networks = (
        NetworkSpec(small, Learning.FIXED, "Sec. 5.2, Fig. 6"),
        NetworkSpec(small, Learning.ADAPTIVE, "Sec. 5.2, Fig. 7, 9"),
        NetworkSpec(small, Learning.GATED),
        NetworkSpec(small, Learning.ORACLE),
        NetworkSpec(large, Learning.FIXED, "Sec. 5.3, Fig. 8"),
    )
    scenarios = []
    for noise in noises:
        for test in tests:
            if test == CONSTANT_30:
                ref = DataRef(CONSTANT_30, noise)
                title = "constant 30 deg"
            else:
                step = tuple(float(v) for v in test.split("->"))
                ref = DataRef("sec5", noise, (sec5_set((step[0], step[1])),))
                title = f"throttle {step[0]:g} -> {step[1]:g} deg"
            scenarios.append(
                Scenario(
                    key=f"sec5-{test.replace('->', '-')}-noise{round(noise * 100)}",
                    section="5.3",
                    title=f"{title}, noise {noise:.0%}",
                    train=DataRef("sec5", noise, tuple(train_sets)),
                    test=ref,
                    networks=networks,
                    paper=_SEC5_PAPER,
                    figure="Fig. 6-9",
                )
            )
    return scenarios


def _sec6(
    key: str,
    title: str,
    train: str,
    test: str,
    fixed_nodes: int,
    fixed_source: str,
    paper: str,
    figure: str,
    adaptive_nodes: int = 60,
) -> Scenario:
    networks = [NetworkSpec(fixed_nodes, Learning.FIXED, fixed_source)]
    if fixed_nodes != adaptive_nodes:
        networks.append(NetworkSpec(adaptive_nodes, Learning.FIXED, "same size as adaptive"))
    networks += [
        NetworkSpec(adaptive_nodes, Learning.ADAPTIVE, "Sec. 5.2 (60 nodes), Sec. 7"),
        NetworkSpec(adaptive_nodes, Learning.GATED),
        NetworkSpec(adaptive_nodes, Learning.ORACLE),
    ]
    return Scenario(
        key=key,
        section=figure.split(":")[0],
        title=title,
        train=DataRef(train, NOISE),
        test=DataRef(test, NOISE),
        networks=tuple(networks),
        paper=paper,
        figure=figure.split(":", 1)[1].strip(),
    )


def _sec6_scenarios() -> list[Scenario]:
    return [
        _sec6(
            "sec6-ref1-ref3",
            "train Ref1 2.5 krpm, test Ref3 3.5 krpm",
            "ref-2.5",
            "ref-3.5",
            100,
            "Fig. 12 caption",
            "Adaptive much better than fixed (Fig. 12, 13); no figure given in the text.",
            "6.1: Fig. 12-13",
        ),
        _sec6(
            "sec6-saw-sine",
            "train saw-tooth reference, test sinusoidal",
            "ref-sawtooth",
            "ref-sine",
            90,
            "Fig. 14 caption",
            "Adaptive 'much better' than fixed; adaptive misclassification below 8 % (Fig. 14).",
            "6.1: Fig. 14",
        ),
        _sec6(
            "sec6-sine-saw",
            "train sinusoidal reference, test saw-tooth",
            "ref-sine",
            "ref-sawtooth",
            90,
            "Fig. 14 caption (reverse test)",
            "'similar results' to saw-tooth -> sinusoidal (no figure shown).",
            "6.1: text after Fig. 14",
        ),
        _sec6(
            "sec6-load",
            "load change: train saw-tooth load, test sinusoidal load",
            "load-sawtooth",
            "load-sine",
            60,
            "not stated; 60 as Sec. 5",
            "Adaptive better than fixed (Fig. 16); no figure given in the text.",
            "6.2: Fig. 15-16",
        ),
        _sec6(
            "sec6-aged",
            "displacement +1 %: train normal engine (3.0 krpm), test aged",
            "ref-3.0",
            "aged",
            60,
            "Fig. 17 caption",
            "Adaptive better than fixed (Fig. 17); no figure given in the text.",
            "6.3: Fig. 17",
        ),
        _sec6(
            "sec6-all",
            "all changes: train fixed 3.0 krpm reference; test saw-tooth reference, "
            "sinusoidal load, displacement +1 %",
            "ref-3.0",
            "combined",
            60,
            "not stated; 60 as Sec. 5",
            "Adaptive 'performs very well' against fixed; adaptive misclassification below "
            "5 % (Fig. 18).",
            "6.4: Fig. 18",
        ),
    ]


def paper_config(seed: int = 0) -> ExperimentConfig:
    """The full reproduction: Sec. 5.3 (3 test sets x 2 noise levels) and Sec. 6 (6 tests)."""
    tests = ("26->34", "34->26", CONSTANT_30)
    sec5 = _sec5_scenarios((0.0, NOISE), SEC5_TRAIN_SETS, tests, small=60, large=150)
    return ExperimentConfig(
        tuple(sec5 + _sec6_scenarios() + _order_checks(sec5[: len(tests)])),
        seed=seed,
        name="full",
    )


REVERSED = tuple(range(len(STATES) - 1, -1, -1))


def _order_checks(scenarios: Sequence[Scenario]) -> list[Scenario]:
    """The given scenarios with the state blocks in reverse order (16 ... 0), fixed and
    adaptive small networks only: how much the adaptive result owes to the order."""
    return [
        replace(
            s,
            key=f"{s.key}-reversed",
            section="5.3 order check",
            title=f"{s.title}, state blocks in reverse order",
            networks=tuple(
                n for n in s.networks if n.learning is not Learning.FIXED or n is s.networks[0]
            ),
            paper="not in the paper (the test sets are in Table 1 order).",
            order=REVERSED,
        )
        for s in scenarios
    ]


def in_order(data: Dataset, order: Sequence[int] | None) -> Dataset:
    """The rows of ``data`` with its state blocks in ``order`` (each block's rows keep their
    order); ``None`` leaves it as stored."""
    if order is None:
        return data
    rows = np.concatenate([np.flatnonzero(data.state == state) for state in order])
    return Dataset(data.X[rows], data.state[rows], data.set_id[rows], data.t_s[rows], data.meta)


QUICK_TRAIN_STEPS = ((22.0, 30.0), (30.0, 38.0), (38.0, 30.0), (30.0, 22.0))


def quick_config(
    seed: int = 0,
    n_hidden: int = 30,
    large: int = 60,
    train_steps: Sequence[tuple[float, float]] = QUICK_TRAIN_STEPS,
) -> ExperimentConfig:
    """A reduced run: Sec. 5.3 without noise on a few training sets (``train_steps``) and the
    26 -> 34 test set, smaller networks (``n_hidden``, and ``large`` for the bigger fixed
    one); no Sec. 6."""
    train = [sec5_set(s) for s in train_steps]
    sec5 = _sec5_scenarios((0.0,), train, ("26->34",), small=n_hidden, large=large)
    return ExperimentConfig(tuple(sec5), seed=seed, name="quick")


# ---- data -------------------------------------------------------------------------------------


def _constant_throttle_set(angle_deg: float, noise: float, seed: int) -> Dataset:
    """17 states x 20 samples at 0.3 s with the throttle held at ``angle_deg`` from the
    (faulty) steady state: the layout of a ``sec5`` set (Table 2 has no constant set)."""
    times = tuple(round(SEC5_SAMPLE_S * k, 9) for k in range(1, SEC5_SAMPLES_PER_STATE + 1))
    mode = OperatingMode.open_loop(Constant(value=angle_deg))
    blocks = []
    for state in STATES:
        run_seed = np.random.SeedSequence([seed, zlib.crc32(CONSTANT_30.encode()), state.index])
        sim = EngineSimulation(
            mode=mode,
            faults=[state.fault(0.0)] if state.index else [],
            noise_fraction=noise,
            seed=int(run_seed.generate_state(1)[0]),
        )
        blocks.append(sim.sample(times))
    n = SEC5_SAMPLES_PER_STATE
    return Dataset(
        np.concatenate(blocks),
        np.repeat(np.arange(len(STATES)), n),
        np.zeros(n * len(STATES)),
        np.tile(np.array(times), len(STATES)),
        {"name": CONSTANT_30, "sample_s": SEC5_SAMPLE_S, "noise_fraction": noise, "seed": seed},
    )


class DataStore:
    """Builds each (data set, noise) once, with all the sets any scenario needs, and hands
    out subsets. ``progress(n)`` is told of every engine run."""

    def __init__(self, refs: Iterable[DataRef], seed: int) -> None:
        self.seed = seed
        self._wanted: dict[tuple[str, float], set[int] | None] = {}
        for ref in refs:
            key = (ref.dataset, ref.noise)
            if ref.set_ids is None or self._wanted.get(key, set()) is None:
                self._wanted[key] = None
            else:
                have = self._wanted.get(key) or set()
                self._wanted[key] = have | set(ref.set_ids)
        self._built: dict[tuple[str, float], Dataset] = {}

    def runs(self) -> int:
        """Engine runs the builds will take."""
        total = 0
        for (name, _), sets in self._wanted.items():
            if name == CONSTANT_30:
                total += len(STATES)
            else:
                total += get_spec(name).runs(None if sets is None else sorted(sets))
        return total

    def get(self, ref: DataRef, progress: Callable[[int], object] | None = None) -> Dataset:
        key = (ref.dataset, ref.noise)
        if key not in self._built:
            sets = self._wanted[key]
            if ref.dataset == CONSTANT_30:
                self._built[key] = _constant_throttle_set(30.0, ref.noise, self.seed)
                if progress is not None:
                    progress(len(STATES))
            else:
                self._built[key] = build_dataset(
                    ref.dataset,
                    seed=self.seed,
                    noise=ref.noise,
                    progress=progress,
                    set_ids=None if sets is None else sorted(sets),
                )
        data = self._built[key]
        return data if ref.set_ids is None else data.subset(ref.set_ids)


# ---- running ----------------------------------------------------------------------------------


def train_network(
    train: Dataset, n_hidden: int, seed: int
) -> tuple[RBFClassifier, SteadyStateNormaliser]:
    """Off-line training (Sec. 5.2) on the normalised data (Sec. 5.1)."""
    normaliser = SteadyStateNormaliser.from_values(train.reference)
    network = RBFClassifier(n_hidden=n_hidden, random_state=seed)
    network.fit(normaliser.normalise(train.X), train.state)
    return network, normaliser


def run_online(
    network: RBFClassifier,
    normaliser: SteadyStateNormaliser,
    test: Dataset,
    learning: Learning,
    window: int,
    threshold: float,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], int]:
    """Run a copy of ``network`` on-line over ``test`` in its order. Returns the decided
    states, the outputs, the size estimates and the count of 'unknown' samples."""
    gated = learning is Learning.GATED
    online = OnlineClassifier(
        copy.deepcopy(network),
        normaliser,
        residual_window=window,
        threshold=threshold,
        adapt=learning in (Learning.ADAPTIVE, Learning.GATED),
        confident_learning=gated,
        novelty_factor=1.5 if gated else NO_NOVELTY_GATE,
    )
    n = len(test)
    decided = np.zeros(n, dtype=np.int64)
    outputs = np.zeros((n, len(STATES)))
    sizes = np.zeros(n)
    unknown = 0
    for k in range(n):
        diagnosis = online.step(test.X[k])
        decided[k] = diagnosis.state
        outputs[k] = diagnosis.outputs
        sizes[k] = diagnosis.size_estimate_percent
        unknown += diagnosis.unknown
        if learning is Learning.ORACLE:
            target = np.zeros(len(STATES))
            target[test.state[k]] = 1.0
            online.network.adapt_one(normaliser.normalise(test.X[k]), target)
    return decided, outputs, sizes, unknown


def evaluations(config: ExperimentConfig) -> int:
    return sum(len(s.networks) for s in config.scenarios) * len(config.windows)


def run_experiments(
    config: ExperimentConfig, progress: Callable[[int], object] | None = None
) -> list[Result]:
    """Build the data, train the networks, run every network with every M on every
    scenario. ``progress(n)`` is called with the engine runs and evaluations done."""
    store = DataStore([r for s in config.scenarios for r in (s.train, s.test)], config.seed)
    trained: dict[tuple[DataRef, int], tuple[RBFClassifier, SteadyStateNormaliser]] = {}
    results = []
    for scenario in config.scenarios:
        train = store.get(scenario.train, progress)
        test = in_order(store.get(scenario.test, progress), scenario.order)
        sample_s = float(test.meta["sample_s"])
        for spec in scenario.networks:
            key = (scenario.train, spec.n_hidden)
            if key not in trained:
                trained[key] = train_network(train, spec.n_hidden, config.seed)
            network, normaliser = trained[key]
            for window in config.windows:
                decided, outputs, sizes, unknown = run_online(
                    network, normaliser, test, spec.learning, window, config.threshold
                )
                results.append(
                    Result(
                        scenario,
                        spec,
                        window,
                        score(test.state, decided, sizes, sample_s),
                        test.state.copy(),
                        decided,
                        outputs,
                        unknown,
                        sample_s,
                    )
                )
                if progress is not None:
                    progress(1)
    return results


def total_work(config: ExperimentConfig) -> int:
    """What ``progress`` will be told in all: engine runs plus evaluations."""
    store = DataStore([r for s in config.scenarios for r in (s.train, s.test)], config.seed)
    return store.runs() + evaluations(config)
