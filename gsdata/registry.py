"""Which stages and steps exist: the only place gsdata names the stage packages.

Stage modules are imported lazily (they pull in OpenCV, torch, ...): `gsdata --help` and a
no-op run over a large root must stay fast. A stage module exposes ``STAGE``, a `Stage`.
Lab plug-ins add steps through modules named in GSDATA_PLUGINS (comma separated) or in the
root's gsdata.toml ``[plugins] modules = [...]``; such a module exposes ``STEPS``.
"""

from __future__ import annotations

import argparse
import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gsdata.errors import GsdataError
from gsdata.step import Step


@dataclass(frozen=True)
class Stage:
    """What a stage module (a package's steps.py, or command.py for a command outside the DAG) exposes as
    ``STAGE``: its config, the steps it runs, and optionally its own command. Its name and one-line help
    are the registry's (:data:`STAGES`), written nowhere else."""

    description: str
    """What `gsdata STAGE --help` says about the stage (a paragraph)."""
    config: type
    steps: tuple[Step, ...] = ()
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None
    """Extra positional arguments or flags beyond the config's fields."""
    command: Callable[[argparse.Namespace, Any], int] | None = None
    """For stages that are not DAG steps: run with (parsed args, effective config) -> exit code."""
    prepare: Callable[[argparse.Namespace, Any], Callable[..., None]] | None = None
    """For DAG stages fed from outside the root (ingest): called with (args, config) before the
    run (it may create the root); returns a callback run under the root lock before planning."""
    common_options: bool = True
    """The command takes the common options (--root, --jobs, --subject, ...)."""


@dataclass(frozen=True)
class StageEntry:
    """A stage as the CLI lists it: its name, one-line help and the module holding its STAGE."""

    name: str
    help: str
    module: str
    steps: bool = True
    """The stage adds steps to the DAG; False for commands (synth-rig, eval, rig) that planning never imports."""


STAGES: tuple[StageEntry, ...] = (
    StageEntry("synth-rig", "generate a synthetic miniature rig recording plus ground truth", "synth.command",
               steps=False),
    StageEntry("ingest", "turn a rig recording into the dataset layout (sync, demosaic, colour)",
               "capture.ingest.steps"),
    StageEntry("calibrate", "ChArUco multi-camera calibration with bundle adjustment", "capture.calibration.steps"),
    StageEntry("align", "align TIMIT prompts to the audio at word and phone level", "capture.align.steps"),
    StageEntry("matte", "alpha mattes from background plates", "tracking.matting.steps"),
    StageEntry("landmarks", "68-point landmarks per view, triangulated to 3D", "tracking.landmarks.steps"),
    StageEntry("track", "multi-view FLAME fitting with GaussianAvatars export", "tracking.fitting.steps"),
    StageEntry("split", "avatar / train / val / test splits", "capture.split.steps"),
    StageEntry("render-splats", "render a Gaussian PLY from one calibrated camera (debug picture)",
               "training.splat.command", steps=False),
    StageEntry("train", "train the Gaussian avatar and the speech model", "training.steps"),
    StageEntry("animate", "drive a subject's speech model with an audio file: meshes and a video",
               "training.speech.command", steps=False),
    StageEntry("release", "package a versioned release with checksums and a datasheet; verify; extract",
               "gsdata.release.command"),
    StageEntry("eval", "judge stages against a synthetic rig's ground truth (the only reader of it)",
               "synth.eval.command", steps=False),
    StageEntry("rig", "the capture rig itself: list connected cameras against rig.json", "capture.probe", steps=False),
    StageEntry("report", "static HTML report of a root: DAG status, stage metrics, pictures", "gsdata.report.command",
               steps=False),
    StageEntry("view", "local web 3D viewer (viser): cameras, landmarks, tracked mesh, splats", "gsdata.view.command",
               steps=False),
)


def entry(name: str) -> StageEntry:
    for e in STAGES:
        if e.name == name:
            return e
    raise GsdataError(f"unknown stage {name!r}")


def load_stage(name: str) -> Stage:
    """Import a stage's module and return its STAGE."""
    e = entry(name)
    stage = importlib.import_module(e.module).STAGE
    if not isinstance(stage, Stage):
        raise TypeError(f"{e.module}.STAGE is not a gsdata Stage")
    return stage


def built_stages() -> list[Stage]:
    return [load_stage(e.name) for e in STAGES]


def plugin_modules(extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    env = tuple(m.strip() for m in os.environ.get("GSDATA_PLUGINS", "").split(",") if m.strip())
    return tuple(dict.fromkeys(env + tuple(extra)))


@dataclass
class StepGraph:
    """Every known step by name, with dependency order."""

    steps: dict[str, Step] = field(default_factory=dict)
    owner: dict[str, str] = field(default_factory=dict)
    """Step name -> the stage (or plug-in module) that provides it."""

    def add(self, step: Step, owner: str) -> None:
        if step.name in self.steps:
            raise GsdataError(f"step {step.name!r} is defined by both {self.owner[step.name]} and {owner}")
        self.steps[step.name] = step
        self.owner[step.name] = owner

    def order(self, names: list[str] | None = None) -> list[Step]:
        """Topological order of `names` (all steps when None), ties broken by name."""
        wanted = set(self.steps) if names is None else set(names)
        done: list[str] = []
        seen: set[str] = set()

        def visit(name: str, path: tuple[str, ...]) -> None:
            if name in seen:
                return
            if name in path:
                raise GsdataError(f"step dependency cycle: {' -> '.join(path + (name,))}")
            for dep in sorted(self.steps[name].after):
                if dep not in self.steps:
                    raise GsdataError(f"step {name} runs after unknown step {dep!r}")
                if dep in wanted:
                    visit(dep, path + (name,))
            seen.add(name)
            done.append(name)

        for name in sorted(wanted):
            visit(name, ())
        return [self.steps[n] for n in done]

    def upstream(self, name: str) -> list[str]:
        """`name` and every step it transitively runs after."""
        out: list[str] = []
        stack = [name]
        while stack:
            n = stack.pop()
            if n in out:
                continue
            if n not in self.steps:
                raise GsdataError(f"unknown step {n!r}")
            out.append(n)
            stack.extend(self.steps[n].after)
        return out

    def resolve(self, target: str) -> list[Step]:
        """A run target: 'all', a step name or a stage name, with everything upstream of it."""
        if target == "all":
            return self.order()
        names = [n for n, owner in self.owner.items() if owner == target] or ([target] if target in self.steps else [])
        if not names:
            known = ", ".join(["all", *sorted(self.steps)])
            raise GsdataError(f"unknown target {target!r}; known: {known}")
        wanted: list[str] = []
        for n in names:
            wanted += self.upstream(n)
        return self.order(sorted(set(wanted)))


def step_graph(plugins: tuple[str, ...] = ()) -> StepGraph:
    """Steps of every built stage plus those of the plug-in modules."""
    graph = StepGraph()
    for e in STAGES:
        if e.module is None or not e.steps:
            continue
        for step in load_stage(e.name).steps:
            graph.add(step, e.name)
    for module in plugin_modules(plugins):
        try:
            steps = importlib.import_module(module).STEPS
        except ImportError as exc:
            raise GsdataError(f"plug-in module {module!r} cannot be imported: {exc}") from exc
        except AttributeError:
            raise GsdataError(f"plug-in module {module!r} defines no STEPS list") from None
        for step in steps:
            graph.add(step, module)
    return graph
