"""An experiment spec (``SPEC.yaml``): a base config, a grid of configs, seeds; and its cells.

.. code-block:: yaml

    name: fetchreach
    preset: fetch-reach                  # the base config (a preset and/or a YAML file)
    set: [buffer.hindsight=none]         # overrides every config gets
    goals_per_episode: 16                # N * m, the same for every config
    seeds: [1, 2, 3, 4, 5]               # the reported seeds
    tuning_seeds: [100]                  # seeds tuning may use; must not meet `seeds`
    configs:
      - {name: N1, teachers: 1}          # MT-ASP with N = 1, m = 16
      - {name: N4, teachers: 4, set: [curriculum.train_intern=true]}
      - {name: no-curriculum, baseline: no_curriculum}
      - {name: random, baseline: random_policy}
      - {name: oracle, baseline: oracle}   # the task's scripted oracle (mtasp.tasks.oracle): the ceiling
      - {name: N1-offline, offline_from: N1}   # a fresh student on N1's goals.jsonl, same seed

A cell is one config at one seed. Every cell's config is built (and so checked) when the
spec is loaded, except an offline cell's, which is its source run's config made offline
(:func:`mtasp.intern.offline.offline_run_config`) once that run has finished.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

from mtasp.config.base import ConfigBase, ConfigError, Range, from_dict, read_file
from mtasp.config.run import RunConfig, load_run_config

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
Kind = Literal["train", "random", "oracle", "offline"]
SCRIPTED: tuple[Kind, ...] = ("random", "oracle")  # evaluated once on the evaluation goals, no training


@dataclass(frozen=True)
class GridConfig(ConfigBase):
    """One row of the grid: MT-ASP with N teachers, a baseline, or an offline intern."""

    name: str = ""
    """The config's name in tables, plots and the results folder."""
    teachers: int = 0
    """N for MT-ASP (m = goals_per_episode / N); 0 for a baseline or an offline intern."""
    baseline: Literal["mtasp", "no_curriculum", "random_policy", "oracle"] = "mtasp"
    """"no_curriculum": the student on random goals; "random_policy": uniformly random actions (the
    floor); "oracle": the task's scripted oracle (``mtasp.tasks.oracle``, the ceiling)."""
    offline_from: str = ""
    """An offline intern: a fresh student trained on this (earlier) config's goal dataset, same seed."""
    set: tuple[str, ...] = ()
    """Overrides of this config alone (after the spec's)."""

    RANGES: ClassVar[dict[str, Range]] = {"teachers": Range(0, 1024)}

    def validate(self) -> None:
        if not _NAME.match(self.name):
            self.fail("name", f"expected letters, digits, '.', '_' or '-', got {self.name!r}")
        if self.offline_from and (self.teachers or self.baseline != "mtasp"):
            self.fail("offline_from", "an offline intern takes no teachers and no baseline")
        elif self.baseline == "mtasp" and not self.offline_from and self.teachers < 1:
            self.fail("teachers", f"MT-ASP needs teachers >= 1, got {self.teachers}")
        elif self.baseline != "mtasp" and self.teachers:
            self.fail("teachers", f"the {self.baseline} baseline takes no teachers (got {self.teachers})")

    @property
    def kind(self) -> Kind:
        if self.offline_from:
            return "offline"
        if self.baseline == "random_policy":
            return "random"
        return "oracle" if self.baseline == "oracle" else "train"


@dataclass(frozen=True)
class ExperimentSpec(ConfigBase):
    """A grid of configs times seeds, on one base config."""

    name: str = ""
    """The experiment's name (the default work folder is runs/experiments/NAME)."""
    preset: str = ""
    """The base preset (empty: the defaults)."""
    config: str = ""
    """A YAML config file applied after the preset (relative to the spec's folder)."""
    set: tuple[str, ...] = ()
    """Overrides every config gets, after the preset and file."""
    goals_per_episode: int = 16
    """N * m: goals per episode, the same for every config (so budgets are equal per episode)."""
    seeds: tuple[int, ...] = ()
    """The seeds every config runs with (the reported ones)."""
    tuning_seeds: tuple[int, ...] = ()
    """Seeds hyper-parameters may have been tuned on: recorded here, never among ``seeds``."""
    configs: tuple[GridConfig, ...] = ()
    """The grid."""

    RANGES: ClassVar[dict[str, Range]] = {
        "goals_per_episode": Range(1, 100_000), "seeds": Range(0, 2**32 - 1),
        "tuning_seeds": Range(0, 2**32 - 1)}

    def validate(self) -> None:
        if not _NAME.match(self.name):
            self.fail("name", f"expected letters, digits, '.', '_' or '-', got {self.name!r}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            self.fail("seeds", f"expected distinct seeds >= 0, got {list(self.seeds)}")
        if set(self.seeds) & set(self.tuning_seeds):
            self.fail("tuning_seeds", f"{sorted(set(self.seeds) & set(self.tuning_seeds))} are also "
                      "reported seeds: tune on other seeds")
        if not self.configs:
            self.fail("configs", "the grid is empty")
        names: set[str] = set()
        for index, grid in enumerate(self.configs):
            where = f"configs[{index}]"
            if grid.name in names:
                self.fail(f"{where}.name", f"{grid.name!r} appears twice")
            if grid.teachers and self.goals_per_episode % grid.teachers:
                self.fail(f"{where}.teachers", f"{grid.teachers} does not divide goals_per_episode "
                          f"({self.goals_per_episode})")
            source = next((g for g in self.configs if g.name == grid.offline_from), None)
            if grid.offline_from and (source is None or source.name not in names or source.kind != "train"):
                self.fail(f"{where}.offline_from", f"{grid.offline_from!r} is not an earlier training config")
            names.add(grid.name)


@dataclass(frozen=True)
class Cell:
    """One config at one seed; ``config`` is None for an offline cell (built from its source run)."""

    grid: GridConfig
    seed: int
    config: RunConfig | None
    overrides: tuple[str, ...] = field(default=())   # an offline cell's overrides of its source config
    order: int = 0                                    # the config's place in the spec (tables follow it)

    @property
    def key(self) -> str:
        return f"{self.grid.name}/seed{self.seed}"

    @property
    def source_key(self) -> str:
        return f"{self.grid.offline_from}/seed{self.seed}"


def load_spec(path: str | Path) -> ExperimentSpec:
    """The spec in the YAML file ``path``; a :class:`ConfigError` naming the field if it is wrong."""
    path = Path(path)
    try:
        spec = from_dict(ExperimentSpec, read_file(path))
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None
    if spec.config:
        spec = dataclasses.replace(spec, config=str((path.parent / spec.config).resolve()))
    return spec


def cells(spec: ExperimentSpec) -> list[Cell]:
    """Every cell of the grid, config-major (a config's seeds together), each config built and checked."""
    from mtasp.learning.loop import baseline_config

    result = []
    for order, grid in enumerate(spec.configs):
        for seed in spec.seeds:
            overrides = [*spec.set, *grid.set, f"seed={seed}", "torch_threads=1"]
            if grid.kind == "offline":
                result.append(Cell(grid, seed, None, tuple(overrides), order))
                continue
            teachers = grid.teachers or 1
            overrides += [f"curriculum.n_teachers={teachers}",
                          f"curriculum.goals_per_teacher={spec.goals_per_episode // teachers}"]
            try:
                config = load_run_config(spec.preset or None, spec.config or None, overrides)
            except ConfigError as error:
                raise ConfigError(f"configs '{grid.name}': {error}") from None
            if grid.baseline != "mtasp":
                config = baseline_config(config, "no_curriculum")
            result.append(Cell(grid, seed, config, order=order))
    return result
