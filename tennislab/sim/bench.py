"""`tennislab bench sim` and `tennislab bench sim-stability`: the simulation loop's speed and safety.

Speed: aggregate policy samples/s of BatchedSim (ball in play, racket tests every physics step)
beside the raw bound, one mujoco.rollout of the same worlds over the same control sequence with
the same thread count and no Python between steps, timed interleaved in one process.
Stability: many ten-second episodes under random PD targets, counting worlds the guard resets.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np

from tennislab.benchmark import compare, machine_description
from tennislab.errors import UserError
from tennislab.io import write_json
from tennislab.sim.core import BatchedSim, SimConfig

ActionMode = Literal["zero", "random"]


@dataclasses.dataclass
class SimBenchArgs:
    worlds: tuple[int, ...] = (64, 256, 1024)
    """world counts to measure"""
    physics_hz: tuple[int, ...] = (120, 360)
    """physics rates to measure (control stays at 30 Hz)"""
    actions: tuple[ActionMode, ...] = ("zero", "random")
    """zero actions, or targets drawn every control step uniformly over each actuator's ctrlrange (+-1 where
    unlimited: radians for the PD hinges, units of the residual gear for the root force)"""
    control_steps: int = 10
    """control steps per timed call"""
    rounds: int = 3
    """interleaved timing rounds (medians reported)"""
    nthread: int | None = None
    """threads for both candidates; None = all cores"""
    per_physics_step: bool = False
    """also time the design not taken: one rollout call per physics step (Python between steps)"""
    seed: int = 0
    json: bool = False
    """print the results as JSON"""
    out: Path | None = None
    """also write the JSON here"""


@dataclasses.dataclass
class StabilityArgs:
    episodes: int = 1000
    """ten-second episodes to run in total"""
    episode_s: float = 10.0
    worlds: int = 250
    """episodes run side by side (episodes is rounded up to a multiple)"""
    physics_hz: int = 120
    nthread: int | None = None
    seed: int = 0
    json: bool = False
    out: Path | None = None


def run(args: SimBenchArgs) -> dict:
    if args.control_steps < 1 or args.rounds < 1 or not args.worlds or not args.physics_hz:
        raise UserError("need control_steps >= 1, rounds >= 1 and at least one world count and rate")
    results = []
    for hz in args.physics_hz:
        for n in args.worlds:
            cfg = SimConfig(num_worlds=n, physics_hz=hz, nthread=args.nthread)
            world = _bench_world(cfg)
            with world.sim as sim:
                for mode in args.actions:
                    results.append(_measure(world, sim, mode, args))
    summary = {
        "benchmark": "sim: policy samples/s at 30 Hz control vs the raw mujoco.rollout bound",
        "machine": machine_description(),
        "threads": SimConfig(nthread=args.nthread).threads,
        "control_steps": args.control_steps,
        "rounds": args.rounds,
        "results": results,
    }
    _emit(summary, args.json, args.out, _format_speed)
    return summary


def stability(args: StabilityArgs) -> dict:
    """Random PD targets every control step for `episodes` episodes; count guard resets."""
    if args.episodes < 1 or args.worlds < 1 or args.episode_s <= 0:
        raise UserError("episodes, worlds and episode_s must be positive")
    cfg = SimConfig(num_worlds=args.worlds, physics_hz=args.physics_hz, nthread=args.nthread)
    world = _bench_world(cfg)
    rng = np.random.default_rng(args.seed)
    steps = int(round(args.episode_s * cfg.control_hz))
    batches = -(-args.episodes // args.worlds)
    all_worlds = np.ones(cfg.num_worlds, dtype=bool)
    with world.sim as sim:
        for _ in range(batches):
            sim.reset(all_worlds, world.qpos0, np.zeros(sim.model.nv))
            for _ in range(steps):
                sim.step(_actions(sim.model, "random", cfg.num_worlds, rng))
        unstable = sim.unstable_total
    summary = {
        "benchmark": "sim-stability: random PD targets, guard resets counted",
        "machine": machine_description(),
        "episodes": batches * args.worlds,
        "episode_s": args.episode_s,
        "physics_hz": args.physics_hz,
        "physics_steps": batches * args.worlds * steps * cfg.substeps,
        "unstable_worlds": unstable,
        "passed": unstable == 0,
    }
    _emit(summary, args.json, args.out, lambda s: f"{s['episodes']} episodes, {s['unstable_worlds']} unstable")
    return summary


@dataclasses.dataclass
class _BenchWorld:
    sim: BatchedSim
    qpos0: np.ndarray
    incoming: tuple[np.ndarray, np.ndarray, np.ndarray]
    """(pos, vel, spin) of a ball launched at the near player, one row"""


def _bench_world(cfg: SimConfig) -> _BenchWorld:
    """One default right-handed player on a hard court, and a groundstroke coming at it."""
    from tennislab.humanoid.builder import HumanoidConfig
    from tennislab.sim.world import make_sim, standing_qpos

    sim, _ = make_sim([HumanoidConfig()], cfg)
    incoming = (np.array([0.0, 12.0, 1.2]), np.array([0.0, -28.0, 3.0]), np.array([-100.0, 0.0, 0.0]))
    return _BenchWorld(sim=sim, qpos0=standing_qpos(sim.model), incoming=incoming)


def _actions(model: mujoco.MjModel, mode: ActionMode, n: int, rng: np.random.Generator) -> np.ndarray:
    if mode == "zero":
        return np.zeros((n, model.nu))
    lo, hi = model.actuator_ctrlrange.T
    limited = model.actuator_ctrllimited.astype(bool)
    lo, hi = np.where(limited, lo, -1.0), np.where(limited, hi, 1.0)
    return rng.uniform(lo, hi, (n, model.nu))


def _measure(world: _BenchWorld, sim: BatchedSim, mode: ActionMode, args: SimBenchArgs) -> dict:
    cfg, model = sim.cfg, sim.model
    rng = np.random.default_rng(args.seed)
    controls = np.stack([_actions(model, mode, cfg.num_worlds, rng) for _ in range(args.control_steps)], axis=1)
    everyone = np.ones(cfg.num_worlds, dtype=bool)
    zero_qvel = np.zeros(model.nv)

    def ours() -> None:
        sim.reset(everyone, world.qpos0, zero_qvel)
        sim.launch_ball(everyone, *world.incoming)
        for k in range(args.control_steps):
            sim.step(controls[:, k])

    # The raw bound: the same worlds, states and piecewise-constant controls in one rollout call.
    sim.reset(everyone, world.qpos0, zero_qvel)
    start = sim.full_state()
    raw_controls = np.ascontiguousarray(np.repeat(controls, cfg.substeps, axis=1))
    raw_pool = mujoco.rollout.Rollout(nthread=cfg.threads)
    raw_datas = [mujoco.MjData(model) for _ in range(cfg.threads)]
    models = [model] * cfg.num_worlds
    nstep = args.control_steps * cfg.substeps

    def raw() -> None:
        raw_pool.rollout(models, raw_datas, start, raw_controls, skip_checks=True, nstep=nstep)

    step_state = np.empty((cfg.num_worlds, 1, start.shape[1]))

    def per_physics_step() -> None:
        state = start
        for k in range(nstep):
            raw_pool.rollout(
                models, raw_datas, state, raw_controls[:, k : k + 1], skip_checks=True, nstep=1, state=step_state
            )
            state = np.ascontiguousarray(step_state[:, 0])

    samples = cfg.num_worlds * args.control_steps
    candidates = {"raw": raw, "sim": ours}
    if args.per_physics_step:
        candidates["per_physics_step"] = per_physics_step
    cpu_seconds: dict[str, list[float]] = {name: [] for name in candidates}
    try:
        timed = {name: (_cpu_timed(fn, cpu_seconds[name]), samples) for name, fn in candidates.items()}
        timings = compare(timed, unit="samples", rounds=args.rounds)
    finally:
        raw_pool.close()
    raw_rate, sim_rate = timings[0].rate, timings[1].rate
    # CPU seconds (all threads) per call: the work each design does, far less disturbed than wall
    # time when other jobs share the cores. Warm-up calls are dropped.
    cpu = {name: statistics.median(values[-args.rounds :]) for name, values in cpu_seconds.items()}
    extra = {}
    if args.per_physics_step:
        extra = {
            "per_physics_step_ratio": timings[2].rate / raw_rate,
            "per_physics_step_cpu_ratio": cpu["raw"] / cpu["per_physics_step"],
        }
    return {
        "physics_hz": cfg.physics_hz,
        "worlds": cfg.num_worlds,
        "actions": mode,
        "samples_per_s": sim_rate,
        "raw_samples_per_s": raw_rate,
        "ratio": sim_rate / raw_rate,
        "cpu_ratio": cpu["raw"] / cpu["sim"],
        "wall_s": {t.name: t.seconds for t in timings},
        "raw_physics_steps_per_s": raw_rate * cfg.substeps,
        "unstable_worlds": sim.unstable_total,
        **extra,
    }


def _cpu_timed(fn, sink: list[float]):
    """fn, also appending the process CPU time of each call to `sink`."""

    def timed() -> None:
        start = time.process_time()
        fn()
        sink.append(time.process_time() - start)

    return timed


def _format_speed(summary: dict) -> str:
    lines = [f"# {summary['benchmark']}  ({summary['machine']}, {summary['threads']} threads)"]
    lines.append(f"  {'hz':>4} {'worlds':>6} {'actions':>7} {'samples/s':>11} {'raw/s':>11} {'ratio':>6} {'cpu':>6}")
    for r in summary["results"]:
        lines.append(
            f"  {r['physics_hz']:>4} {r['worlds']:>6} {r['actions']:>7} {r['samples_per_s']:>11.0f}"
            f" {r['raw_samples_per_s']:>11.0f} {r['ratio']:>6.3f} {r['cpu_ratio']:>6.3f}"
        )
    return "\n".join(lines)


def _emit(summary: dict, as_json: bool, out: Path | None, fmt) -> None:
    print(json.dumps(summary, indent=2) if as_json else fmt(summary))
    if out is not None:
        write_json(out, summary)
