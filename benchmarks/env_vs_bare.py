"""Our parallel env's step against a bare PyBullet loop of the same arm (goal: ≤ 1.10×).

The bare loop is what a minimal hand-written env would do per control step, written
out here with raw pybullet calls on the same world (built by the same backend, so the
arm, obstacles, solver and time step are identical): one motor command for all
joints, ``k`` physics substeps, joint and link state reads, one closest-points query
per obstacle (the proximity sensors) and a contact query after every substep. It replays exactly the
joint velocities the env commanded, with the solver settings the env used at each step and,
for steps the env drove by computed torques (arms of 4+ modules while no link touches), the
same control written out: per substep the inverse dynamics' torques, a torque command, the
substep and a joint read. So both do the same physics. The env in addition
parses the action dict, applies the actuator limits, computes kinematics, proximity,
observations, reward and infos.

Run: ``python -m benchmarks.env_vs_bare`` (≈ 15 s). Prints µs per step of both, the
ratio and their difference, for several substep counts (the difference is not the env's own
Python cost: the bare loop's link-state and closest-point queries, which the env replaces by
its compiled kinematics, cost about as much). ``--instructions`` adds cachegrind's counts.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pybullet

import mdc_env
from benchmarks._timing import interleaved_samples, per_unit, print_machine, round_ratios
from mdc_env.sim.pybullet import GLOBAL_CFM

SCENARIO = "paper_two_bars_clear"


def _actions(steps: int) -> list[dict[str, np.ndarray]]:
    """A smooth deterministic command sequence (sinusoids per joint), the same for every case."""
    t = np.arange(steps)[:, None, None] * 0.1
    phase = np.arange(12).reshape(1, 6, 2)
    rates = 0.6 * np.sin(0.8 * t + phase)
    return [{f"module_{i}": rates[s, i] for i in range(6)} for s in range(steps)]


def _env(physics_dt: float):
    return mdc_env.parallel_env(scenario=SCENARIO, physics_dt=physics_dt, max_cycles=10**9, terminate_on_success=False)


def _commanded_velocities(physics_dt: float, actions) -> list[tuple[list[float], float, bool]]:
    """Per step, the joint velocities the env's actuator model commanded for ``actions``, the
    solver's constraint mixing (CFM) it stepped with and whether computed torques drove the
    whole step: what the bare loop replays."""
    env = _env(physics_dt)
    env.reset(seed=0)
    out = []
    for act in actions:
        env.step(act)
        sim = env._sim
        cfm = GLOBAL_CFM if sim._regularized else 0.0  # PyBullet does not report it back
        out.append((sim.joint_state()[1].reshape(-1).tolist(), cfm, sim._torque_mode))
    env.close()
    return out


def env_case(physics_dt: float, actions, block: int | None = None):
    """Our env stepping through ``actions`` (the first ``block`` of them per timed block, default all)."""
    env = _env(physics_dt)
    actions = actions[:block]

    def run() -> float:
        env.reset(seed=0)
        return _seconds_per_step(env.step, actions)

    return run


def _seconds_per_step(step, actions) -> float:
    """Seconds per call of ``step`` over ``actions``."""

    def work() -> int:
        for act in actions:
            step(act)
        return len(actions)

    return per_unit(work)


def bare_case(physics_dt: float, actions, block: int | None = None):
    """The bare loop replaying the env's commands for ``actions`` (the first ``block`` of them per block)."""
    env = _env(physics_dt)  # only to build the identical world; stepped by hand below
    env.reset(seed=0)
    sim = env._sim
    cid = sim._cid  # raw pybullet calls with the client id, as the env's hot path makes them
    arm_id, joints, torques = sim._arm_id, sim._joints, sim._torques
    links = list(range(2 * env.arm.num_modules))
    obstacles = sim._obstacle_ids
    sensor_range = float(env.arm.modules[0].sensor_range)
    substeps = sim.substeps
    velocities = _commanded_velocities(physics_dt, actions)[:block]
    start = env.episode.joint_angles
    order = sim._joints  # our joint order ↔ PyBullet's index order (a pairwise swap)
    indices = list(range(len(order)))
    rate = 1.0 / sim.physics_dt
    zero = [0.0] * len(order)

    def torque_substeps(v: list[float]) -> None:
        """Computed-torque control, written out: per substep the inverse dynamics' torques that reach v."""
        target = [v[k] for k in order]
        states = pybullet.getJointStates(arm_id, indices, physicsClientId=cid)
        q, qd = [x[0] for x in states], [x[1] for x in states]
        for _ in range(substeps):
            accelerations = [(t - x) * rate for t, x in zip(target, qd, strict=True)]
            tau = pybullet.calculateInverseDynamics(arm_id, q, qd, accelerations, physicsClientId=cid)
            pybullet.setJointMotorControlArray(
                arm_id, indices, pybullet.TORQUE_CONTROL, forces=tau, physicsClientId=cid
            )
            pybullet.stepSimulation(physicsClientId=cid)
            pybullet.getContactPoints(bodyA=arm_id, physicsClientId=cid)
            states = pybullet.getJointStates(arm_id, indices, physicsClientId=cid)
            q, qd = [x[0] for x in states], [x[1] for x in states]

    def run() -> float:
        sim.set_joint_state(start, np.zeros_like(start))
        state = {"cfm": None, "torque": None}

        def work() -> int:
            for v, cfm, torque in velocities:
                if cfm != state["cfm"]:  # the same solver settings as the env, changed when the env changed them
                    pybullet.setPhysicsEngineParameter(globalCFM=cfm, physicsClientId=cid)
                    state["cfm"] = cfm
                if torque:
                    if state["torque"] is not True:  # motors off, as the env switches them
                        pybullet.setJointMotorControlArray(
                            arm_id,
                            joints,
                            pybullet.VELOCITY_CONTROL,
                            targetVelocities=zero,
                            forces=zero,
                            physicsClientId=cid,
                        )
                    torque_substeps(v)
                else:
                    pybullet.setJointMotorControlArray(
                        arm_id,
                        joints,
                        pybullet.VELOCITY_CONTROL,
                        targetVelocities=v,
                        forces=torques,
                        physicsClientId=cid,
                    )
                    for _ in range(substeps):
                        pybullet.stepSimulation(physicsClientId=cid)
                        # The env collects contacts after every substep (a link can touch and leave within a step).
                        pybullet.getContactPoints(bodyA=arm_id, physicsClientId=cid)
                state["torque"] = torque
                pybullet.getJointStates(arm_id, joints, physicsClientId=cid)
                _link_and_proximity_queries(cid, arm_id, links, obstacles, sensor_range)
            return len(velocities)

        return per_unit(work)

    return run


def _link_and_proximity_queries(cid: int, arm_id: int, links: list[int], obstacles, sensor_range: float) -> None:
    """The bare loop's per-step link-state read and one closest-points query per obstacle."""
    pybullet.getLinkStates(arm_id, links, physicsClientId=cid)
    for body in obstacles:
        pybullet.getClosestPoints(arm_id, body, sensor_range, physicsClientId=cid)


def own_work_case(actions):
    """The env's step with its physics replaced by a no-op (joint state frozen after a few steps):
    the env's own work per step, everything it adds to the physics."""
    env = _env(0.01)
    env.reset(seed=0)
    for act in actions[:30]:
        env.step(act)
    env._sim.step = lambda *args, **kwargs: None  # a measurement device: the world stands still

    def run() -> float:
        return _seconds_per_step(env.step, actions)

    return run


def bare_queries_case(actions):
    """The bare loop's per-step link-state read and closest-point queries alone (no stepping):
    what the env replaces by its compiled kinematics and capsule distances."""
    env = _env(0.01)
    env.reset(seed=0)
    sim = env._sim
    cid, arm_id, obstacles = sim._cid, sim._arm_id, sim._obstacle_ids
    links = list(range(2 * env.arm.num_modules))
    sensor_range = float(env.arm.modules[0].sensor_range)

    def run() -> float:
        assert sim.connected  # the closure keeps the world alive

        def work() -> int:
            for _ in actions:
                _link_and_proximity_queries(cid, arm_id, links, obstacles, sensor_range)
            return len(actions)

        return per_unit(work)

    return run


def profile(actions, steps: int = 300) -> None:
    """Where an env step's time goes: cProfile over ``steps`` steps at the defaults, as shares of the step."""
    import cProfile
    import pstats

    env = _env(0.01)
    env.reset(seed=0)
    profiler = cProfile.Profile()
    profiler.enable()
    done = 0
    while done < steps:
        for act in actions:
            env.step(act)
        done += len(actions)
    profiler.disable()
    stats = pstats.Stats(profiler).stats  # {(file, line, name): (cc, nc, tt, ct, callers)}
    total = sum(tt for _, _, tt, _, _ in stats.values())
    calls = sum(nc for _, nc, _, _, _ in stats.values())

    def share(file_part: str, name: str) -> float:
        return sum(ct for (f, _, n), (_, _, _, ct, _) in stats.items() if file_part in f and n == name) / total

    parts = [
        ("physics (backend step: motor command + substeps)", "sim/pybullet.py", "step"),
        ("PyBullet joint state read", "sim/pybullet.py", "joint_state"),
        ("PyBullet contact read", "sim/pybullet.py", "contacts"),
        ("readings: kinematics, capsule distances, proximity", "mdc_env/workspace.py", "read"),
        ("observations", "mdc_env/env.py", "_observations"),
        ("actuator limits", "mdc_env/workspace.py", "limit_velocity"),
        ("infos", "mdc_env/env.py", "_infos"),
        ("reward terms", "mdc_env/workspace.py", "reward"),
        ("action parsing", "mdc_env/env.py", "_parse_actions"),
    ]
    print(f"\ncProfile of {done} env steps at the defaults: {calls / done:.0f} function calls per step")
    print("| part of env.step | share |")
    print("|---|---|")
    for label, file_part, name in parts:
        print(f"| {label} | {share(file_part, name) * 100:.0f} % |")


#: cachegrind's events, summed as printed: instructions, instruction-cache (L1) misses, data-cache
#: (L1) read and write misses, mispredicted conditional and indirect branches.
_EVENTS = {
    "instructions": ("Ir",),
    "I1 misses": ("I1mr",),
    "D1 misses": ("D1mr", "D1mw"),
    "branch mispredictions": ("Bcm", "Bim"),
}


def events_per_step(case: str, physics_dt: float, short: int = 40, long: int = 120) -> dict[str, float]:
    """Machine events per control step of ``case`` (``env`` or ``bare``), counted by cachegrind.

    Counts do not depend on the machine's load, unlike times on a shared VM; the cache and
    branch figures come from cachegrind's simulation of this machine's caches and a generic
    branch predictor (telling where wall time beyond the instructions may go, not measuring it).
    The case runs once with ``short`` and once with ``long`` steps per block, after the same
    setup (which is built for ``long`` steps either way); the difference over ``long − short``
    steps is the per-step count, without the setup and the interpreter's start.
    """
    totals = []
    for block in (short, long):
        with tempfile.TemporaryDirectory() as folder:
            out = Path(folder) / "cachegrind.out"
            command = [sys.executable, "-m", "benchmarks.env_vs_bare", "--run-case", case]
            command += ["--physics-dt", repr(physics_dt), "--steps", str(long), "--block", str(block)]
            tool = ["valgrind", "--tool=cachegrind", "--cache-sim=yes", "--branch-sim=yes"]
            subprocess.run(
                [*tool, f"--cachegrind-out-file={out}", *command],
                check=True,
                capture_output=True,
                env={**os.environ, "PYTHONHASHSEED": "0"},  # string hashing, hence dict probing, fixed
            )
            lines = out.read_text().splitlines()
            names = next(line for line in lines if line.startswith("events:")).split()[1:]
            values = next(line for line in lines if line.startswith("summary:")).split()[1:]
            totals.append(dict(zip(names, map(int, values), strict=True)))
    return {
        label: sum(totals[1][e] - totals[0][e] for e in events) / (long - short) for label, events in _EVENTS.items()
    }


def _print_instructions() -> None:
    if shutil.which("valgrind") is None:
        print("\n(valgrind not found: instruction counts skipped)")
        return
    print("\nMachine events per control step (cachegrind; independent of the machine's load;")
    print("cache misses and mispredictions simulated)")
    print("| physics_dt (s) | substeps | event | bare PyBullet loop | our env | ratio |")
    print("|---|---|---|---|---|---|")
    for physics_dt in (1 / 240, 0.01):
        bare, ours = (events_per_step(case, physics_dt) for case in ("bare", "env"))
        for label in _EVENTS:
            print(
                f"| {physics_dt:.4g} | {round(0.1 / physics_dt)} | {label} | {bare[label]:,.0f} | {ours[label]:,.0f} "
                f"| {ours[label] / bare[label]:.3f}× |"
            )


def _run_one_case(name: str, physics_dt: float, steps: int, block: int) -> None:
    """Set up ``name`` for ``steps`` actions and run one block of ``block`` steps (under cachegrind)."""
    case = {"env": env_case, "bare": bare_case}[name](physics_dt, _actions(steps), block)
    case()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="control steps per timed block")
    parser.add_argument("--rounds", type=int, default=15, help="interleaved timing rounds (median kept)")
    parser.add_argument("--profile", action="store_true", help="also print where an env step's time goes")
    parser.add_argument(
        "--instructions",
        action="store_true",
        help="also count instructions, cache misses and mispredictions per step with cachegrind (≈ 6 min)",
    )
    parser.add_argument("--run-case", choices=("env", "bare"), help=argparse.SUPPRESS)
    parser.add_argument("--physics-dt", type=float, default=0.01, help=argparse.SUPPRESS)
    parser.add_argument("--block", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.run_case:
        _run_one_case(args.run_case, args.physics_dt, args.steps, args.block)
        return
    print_machine()
    actions = _actions(args.steps)
    print(f"{SCENARIO}, 6 modules, 2 obstacles, control_dt 0.1 s; µs per control step, median of {args.rounds}")
    print("interleaved rounds; the ratio is the median of the rounds' ratios, with their quartiles")
    print("| physics_dt (s) | substeps | bare PyBullet loop | our env | ratio (quartiles) | env − bare |")
    print("|---|---|---|---|---|---|")
    # 1/240 s is the substep the goal was set with (PyBullet's default); 0.01 s is our default.
    for physics_dt in (1 / 240, 0.01, 0.05, 0.1):
        samples = interleaved_samples(
            {"bare": bare_case(physics_dt, actions), "env": env_case(physics_dt, actions)}, rounds=args.rounds
        )
        bare, ours = statistics.median(samples["bare"]) * 1e6, statistics.median(samples["env"]) * 1e6
        ratios = round_ratios(samples, "env", "bare")
        low, mid, high = statistics.quantiles(ratios, n=4)
        substeps = round(0.1 / physics_dt)
        print(
            f"| {physics_dt:.4g} | {substeps} | {bare:.0f} | {ours:.0f} | {statistics.median(ratios):.2f}× "
            f"({low:.2f}–{high:.2f}) | {ours - bare:.0f} µs |"
        )
    samples = interleaved_samples(
        {"own": own_work_case(actions), "queries": bare_queries_case(actions)}, rounds=args.rounds
    )
    own, queries = (statistics.median(samples[name]) * 1e6 for name in ("own", "queries"))
    print(f"\nthe env's own work per step (its physics replaced by a no-op): {own:.1f} µs")
    print(f"the bare loop's link-state read and closest-point queries per step: {queries:.1f} µs")
    if args.instructions:
        _print_instructions()
    if args.profile:
        profile(actions)


if __name__ == "__main__":
    main()
