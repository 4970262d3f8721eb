"""Camera perception (issue 25): detection vs the simulator's truth, stacking with the camera vs ground truth, cost.

1. **Detection.** `SCENES` rendered scenes per robot, each a random stable cube arrangement (three
   on the table, a column of two, a tower of three, drawn a third each as `runtime.trials` draws
   shapes) with a random yaw per cube and offsets within its cell (table cubes up to `TABLE_OFFSET_M`
   from the centre, a stacked cube up to `STACK_OFFSET_M` from the one under it), and the arm where
   the stack really puts it, a quarter each: above a cell at travel height (gripper open), down at
   a graspable cube (TCP at its centre, open), carrying the top cube of a column at travel height,
   and setting it down (TCP a cube above a column's top, closed). The arm's joints come from the
   world's own gripper-down IK seeded at its home pose (`home_configuration`). `CameraRig` renders
   colour and depth (with the camera file's depth noise), `CubeDetector` finds the cubes; each
   cube of each scene is a sighting, compared with the pose it was put in. A missed sighting is
   *hidden* when no tag of the cube is in the camera's line of sight (facing it, inside the image,
   and no rendered depth in front of any of 25 points over it: the arm, a finger or another cube
   covers it), else *failed*. The error's baseline is ground-truth perception's own: the stack's
   perception adds Gaussian noise (`noise_m` per axis) to the simulator's poses, drawn here for as
   many sightings.
2. **Stacking.** `TRIALS` random trials per robot, drawn as `runtime run --episodes N --seed 0` draws
   them (the goal kinds the high level declares), each run by the camera stack and by the
   ground-truth stack on the same episode (seed), the order alternating: successes, mean simulated
   time and decisions side by side; a failed camera episode is listed with its failure.
3. **Cost.** Wall and CPU seconds per episode of the camera stack vs the ground-truth stack on the
   same episodes (also per simulated second, since the camera stack may take longer), and render
   and detect per frame against what the ground-truth stack costs per camera frame period (its
   wall time per 1 / rate_hz simulated); a `--gif` episode of the camera stack (the camera view
   drawn beside the scene, runtime/gif.py) vs the same episode without.

`BENCH_CAMERA_SCENES`, `BENCH_CAMERA_TRIALS` and `BENCH_CAMERA_ROBOTS` (panda,ur5e) shrink it for a look.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.common import Result, home_with_agents, median, percentile

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = os.environ.get("BENCH_CAMERA_ROBOTS", "panda,ur5e").split(",")
SCENES = int(os.environ.get("BENCH_CAMERA_SCENES", "250"))
TRIALS = int(os.environ.get("BENCH_CAMERA_TRIALS", "20"))
GIF_REPEATS = 3
SEED = 0
AGENTS = ["high_stacking", "low_reach_panda", "low_reach_ur5e"]
TABLE_OFFSET_M, STACK_OFFSET_M = 0.012, 0.004
PHASES = ("travel", "at cube", "carrying", "setting down")
FAR_M = 0.025  # a sighting this far off could round to another level: listed apart


@dataclass
class Detection:
    sightings: int = 0
    in_sight: int = 0  # a tag of the cube wholly in the camera's line of sight
    detected: int = 0
    hidden: int = 0  # missed, no tag in line of sight
    failed: int = 0  # missed with a tag in line of sight
    failed_oblique: int = 0  # of those, the best tag seen at more than 70° from its normal
    through: int = 0  # detected although no tag was wholly in line of sight (partly covered)
    far: int = 0
    errors: list[float] = field(default_factory=list)
    by_phase: dict[str, list[int]] = field(default_factory=dict)  # phase -> [detected, sightings]
    render_s: list[float] = field(default_factory=list)
    detect_s: list[float] = field(default_factory=list)


# ---- 1. detection on rendered scenes ---------------------------------------------------------------

def _workspace(stack: str):
    from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec

    with open(ROOT / "examples" / f"{stack}.toml", "rb") as handle:
        return WorkspaceSpec(**tomllib.load(handle)["workspace"])


def _arrangement(rng: np.random.Generator, ws) -> list[tuple[np.ndarray, float]]:
    """(centre in base_link, yaw) of the three cubes of a random stable arrangement, in cube order."""
    from agentpkg.runtime.tasks.stacking import grid

    shape = grid.SHAPES[int(rng.integers(len(grid.SHAPES)))]
    goals = [g for g in grid.arrange_goals() if grid.goal_shape(g) == shape]
    cells = sorted(goals[int(rng.integers(len(goals)))], key=lambda cell: cell[2])  # bottom first
    placed: dict[tuple[int, int], np.ndarray] = {}
    centres = []
    for r, c, h in cells:
        x, y, z = ws.cell_position(r, c, h)
        if h == 0:
            xy = np.array([x, y]) + rng.uniform(-TABLE_OFFSET_M, TABLE_OFFSET_M, 2)
        else:
            xy = placed[r, c][:2] + rng.uniform(-STACK_OFFSET_M, STACK_OFFSET_M, 2)
        placed[r, c] = np.array([xy[0], xy[1], z])
        centres.append(placed[r, c])
    order = rng.permutation(3)  # which cube stands where
    return [(centres[int(i)], float(rng.uniform(-math.pi / 4, math.pi / 4))) for i in order]


def _tops(cubes: list[tuple[np.ndarray, float]]) -> list[int]:
    """The cubes nothing rests on (graspable)."""
    return [i for i, (c, _) in enumerate(cubes)
            if not any(j != i and np.hypot(*(o[:2] - c[:2])) < 0.02 and o[2] > c[2] for j, (o, _) in enumerate(cubes))]


def _scene(rng: np.random.Generator, ws, phase: str):
    """(the cubes (centre, yaw), TCP goal, the carried cube or None, gripper closed) of one scene."""
    cubes = _arrangement(rng, ws)
    tops = _tops(cubes)
    if phase == "travel":
        r, c = (int(v) for v in rng.integers(3, size=2))
        x, y, _ = ws.cell_position(r, c, 0)
        return cubes, np.array([x, y, ws.travel_height]), None, False
    if phase == "at cube":
        target = cubes[int(rng.choice(tops))][0]
        return cubes, target.copy(), None, False
    held = int(rng.choice(tops))
    others = [i for i in range(3) if i != held]
    if phase == "carrying":
        r, c = (int(v) for v in rng.integers(3, size=2))
        x, y, _ = ws.cell_position(r, c, 0)
        return cubes, np.array([x, y, ws.travel_height]), held, True
    rest = [cubes[i] for i in others]
    under = rest[int(rng.choice(_tops(rest)))][0]  # set down on a cube nothing else rests on
    return cubes, under + np.array([0.0, 0.0, ws.cube_size + 0.005]), held, True


class _Arm:
    """Joint vectors for rendering: the world's IK, seeded at its home pose, and the fingers."""

    def __init__(self, robot: str, ws):
        from agentpkg.runtime.robots.lookup import get_robot
        from agentpkg.runtime.robots.sim import RobotSim, p
        from agentpkg.runtime.worlds.pybullet_world import home_configuration

        self.model = get_robot(robot)
        sim = RobotSim(self.model, table=False, visuals="none")
        self.joints = p.getNumJoints(sim.body, physicsClientId=sim.client)
        self.arm, self.fingers = sim.arm, sim.fingers
        sim.close()
        x, y, _ = ws.cell_position(1, 1, 2)
        self.home = np.array(home_configuration(self.model, (x, y, ws.travel_height)))
        m = self.model
        per = (m.finger_open - m.finger_closed) / (m.gripper_width_open - m.gripper_width_closed)
        self.on_cube = m.finger_closed + per * (ws.cube_size - m.gripper_width_closed)

    def pose(self, tcp: np.ndarray, closed: bool) -> tuple[list[float], float] | None:
        """(every joint's position, the tool's yaw), or None when the IK does not reach `tcp`."""
        from agentpkg.runtime.robots.ik_solver import solve_ik

        q, err, axis = solve_ik(self.model, tcp, self.home, iterations=300, tol=1e-5)
        if float(err) > 2e-3 or float(axis) > 1e-3:
            return None
        full = [0.0] * self.joints
        for j, value in zip(self.arm, q):
            full[j] = float(value)
        for j in self.fingers:
            full[j] = float(self.on_cube if closed else self.model.finger_open)
        _, rot = self.model.fk(q)
        return full, float(math.atan2(rot[1, 0], rot[0, 0]))


def _in_sight(camera, depth: np.ndarray, centre: np.ndarray, rotation: np.ndarray, half: float) -> float | None:
    """The cosine between the view ray and the normal of the best tag wholly in the camera's line of
    sight (facing it, inside the image, no depth in front of it), or None when none is."""
    from agentpkg.runtime.vision import markers

    image = depth.reshape(depth.shape[0], depth.shape[1])
    grid = np.linspace(-1.0, 1.0, 5)
    a, b = (g.ravel() for g in np.meshgrid(grid, grid))
    best = None
    for normal, u, v in markers.FACES:
        n, u, v = rotation @ np.asarray(normal, float), rotation @ np.asarray(u, float), rotation @ np.asarray(v, float)
        face = centre + half * n
        ray = camera.position - face
        cos = float(n @ ray / np.linalg.norm(ray))
        if cos <= 0.0:
            continue
        s = half * markers.TAG_FRACTION * 0.95
        points = face + s * (a[:, None] * u + b[:, None] * v)
        pixels = camera.project(points)
        if not ((pixels >= 0).all() and (pixels[:, 0] <= camera.width - 1).all()
                and (pixels[:, 1] <= camera.height - 1).all()):
            continue
        z = (points - camera.position) @ camera.R[:, 2]
        rendered = image[np.rint(pixels[:, 1]).astype(int), np.rint(pixels[:, 0]).astype(int)]
        # the neighbouring pixel's centre on the same face may lie nearer by the slope over half a pixel
        slope = math.tan(min(math.acos(cos), math.radians(85)))
        tolerance = 0.004 + 0.7 * z / camera.K[0, 0] * slope
        if (rendered > z - tolerance).all():
            best = cos if best is None else max(best, cos)
    return best


def _detection(robot: str, stack: str, camera) -> Detection:
    from agentpkg.runtime.robots.sim import p
    from agentpkg.runtime.vision.detect import CubeDetector
    from agentpkg.runtime.vision.render import CameraRig

    ws = _workspace(stack)
    arm = _Arm(robot, ws)
    rig = CameraRig(arm.model, ws.cube_size, camera)
    detector = CubeDetector(camera, ws.cube_size, 3)
    rng = np.random.default_rng([SEED, 0xCA3E, len(robot)])
    found = Detection(by_phase={phase: [0, 0] for phase in PHASES})
    try:
        index = 0
        while index < SCENES:
            phase = PHASES[index % len(PHASES)]
            cubes, tcp, held, closed = _scene(rng, ws, phase)
            pose = arm.pose(tcp, closed)
            if pose is None:
                continue  # out of this arm's reach: draw another
            q, tool_yaw = pose
            if held is not None:
                cubes[held] = (tcp.copy(), tool_yaw)
            placed = [p.multiplyTransforms(*rig.frames.base, centre.tolist(), p.getQuaternionFromEuler([0, 0, yaw]))
                      for centre, yaw in cubes]
            rig.seed(index)
            start = time.perf_counter()
            rgb, depth = rig.render((q, placed))
            middle = time.perf_counter()
            sightings = detector.detect(rgb, depth)
            found.render_s.append(middle - start)
            found.detect_s.append(time.perf_counter() - middle)
            for cube, (centre, yaw) in enumerate(cubes):
                found.sightings += 1
                found.by_phase[phase][1] += 1
                rotation = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler([0, 0, yaw]))).reshape(3, 3)
                sight = _in_sight(camera, depth, centre, rotation, ws.cube_size / 2)
                found.in_sight += sight is not None
                if cube in sightings:
                    error = float(np.linalg.norm(sightings[cube].position - centre))
                    found.detected += 1
                    found.by_phase[phase][0] += 1
                    found.errors.append(error)
                    found.far += error > FAR_M
                    found.through += sight is None
                elif sight is None:
                    found.hidden += 1
                else:
                    found.failed += 1
                    found.failed_oblique += sight < math.cos(math.radians(70))
            index += 1
    finally:
        rig.close()
    return found


def _ground_truth_errors(count: int) -> list[float]:
    """What ground-truth perception's noise puts between the simulator's pose and the one it reports."""
    from agentpkg.runtime.tasks.stacking.perception import DEFAULTS

    noise = np.random.default_rng([SEED, 0x7E5C]).normal(0.0, DEFAULTS["noise_m"], (max(count, 1), 3))
    return np.linalg.norm(noise, axis=1).tolist()


def _detection_results(robot: str, found: Detection) -> list[Result]:
    n, visible = found.sightings, found.in_sight
    phases = ", ".join(f"{phase} {d}/{s}" for phase, (d, s) in found.by_phase.items())
    rate = Result(f"{robot}: cubes detected per sighting", 100 * found.detected / n, "%", 100 * visible / n,
                  "a tag in line of sight", found.detected / visible if visible else 0.0,
                  note=f"{SCENES} scenes, {n} sightings: {found.detected} detected, missed {found.hidden} hidden "
                       f"(no tag in line of sight) and {found.failed} failed (a tag in sight; "
                       f"{found.failed_oblique} of them at over 70°); {found.through} detected partly covered; "
                       f"{found.far} off by over {FAR_M * 1e3:.0f} mm; detected by arm pose: {phases}")
    errors, truth = found.errors or [float("nan")], _ground_truth_errors(len(found.errors))
    out = [rate]
    for label, q in (("median", 50), ("p95", 95)):
        figure, base = percentile(errors, q) * 1e3, percentile(truth, q) * 1e3
        out.append(Result(f"{robot}: position error {label}", figure, "mm", base, "ground-truth perception's noise",
                          figure / base, note=f"{len(found.errors)} detected sightings, centre vs the simulator's"))
    return out


# ---- 2. and 3. stacking with the camera vs ground truth, and the cost ------------------------------

@dataclass
class Episodes:
    success: list[bool] = field(default_factory=list)
    sim_s: list[float] = field(default_factory=list)
    decisions: list[int] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    cpu_s: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)


def _timed_episode(scheduler, episode, into: Episodes) -> None:
    cpu = time.process_time()
    result = scheduler.run_episode(episode)
    into.cpu_s.append(time.process_time() - cpu)
    into.wall_s.append(result.wall_time_s)
    into.success.append(result.success)
    into.sim_s.append(result.sim_time_s)
    into.decisions.append(result.high_steps)
    if not result.success:
        into.failures.append(f"#{episode.index} {episode.trial.to_dict()['cubes']}->{list(episode.trial.goal)}: "
                             f"{result.failure}")


def _stacking(robot: str, ground: str, camera_stack: str) -> tuple[Episodes, Episodes, list]:
    from agentpkg.runtime import session
    from agentpkg.runtime.cli.run import stack_trials
    from agentpkg.runtime.scheduler import Scheduler
    from agentpkg.runtime.trials import episodes

    truth, seen = session.load(ROOT / "examples" / f"{ground}.toml"), session.load(ROOT / "examples" / f"{camera_stack}.toml")
    try:
        trials = stack_trials(seen, None, "", TRIALS, SEED, None)
        runs = episodes(trials, SEED)
        by_truth, by_camera = Scheduler(truth.built), Scheduler(seen.built)
        by_truth.run_episode(runs[0])  # warm-up: sessions, IK caches, the camera's rig and detector
        by_camera.run_episode(runs[0])
        a, b = Episodes(), Episodes()
        for i, episode in enumerate(runs):  # the order alternates, so both see the same moments of load
            for scheduler, into in ((by_camera, b), (by_truth, a))[:: 1 if i % 2 else -1]:
                _timed_episode(scheduler, episode, into)
    finally:
        truth.built.close()
        seen.built.close()
    return a, b, runs


def _gif_cost(camera_stack: str, episode) -> Result:
    from agentpkg.runtime import session
    from agentpkg.runtime.gif import GifRecorder
    from agentpkg.runtime.scheduler import Scheduler

    loaded = session.load(ROOT / "examples" / f"{camera_stack}.toml")
    try:
        scheduler = Scheduler(loaded.built)
        scheduler.run_episode(episode)
        plain, with_gif, frames = [], [], 0
        for _ in range(GIF_REPEATS):
            plain.append(scheduler.run_episode(episode).wall_time_s)
            start = time.perf_counter()
            recorder = GifRecorder(loaded.built.world)
            scheduler.run_episode(episode, recorder.on_tick)
            with tempfile.TemporaryDirectory() as folder:
                frames = recorder.save(Path(folder) / "run.gif")
            with_gif.append(time.perf_counter() - start)
    finally:
        loaded.built.close()
    return Result(f"{camera_stack}: episode with --gif", median(with_gif), "s", median(plain), "same episode, no gif",
                  median(with_gif) / median(plain), goal="<= 1.5x",
                  note=f"{frames} frames, each the scene and the camera's view with its tags outlined")


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def _stacking_results(robot: str, camera_stack: str, truth: Episodes, seen: Episodes, camera, found: Detection
                      ) -> list[Result]:
    n = len(truth.success)
    failures = "; ".join(seen.failures) or "none"
    wall = Result(f"{camera_stack}: episode wall s", median(seen.wall_s), "s", median(truth.wall_s),
                  "ground-truth stack", median(seen.wall_s) / median(truth.wall_s),
                  note=f"CPU {median(seen.cpu_s):.2f} vs {median(truth.cpu_s):.2f} s = "
                       f"{median(seen.cpu_s) / median(truth.cpu_s):.2f}x; per simulated second "
                       f"{sum(seen.wall_s) / sum(seen.sim_s):.3f} vs {sum(truth.wall_s) / sum(truth.sim_s):.3f} s = "
                       f"{(sum(seen.wall_s) / sum(seen.sim_s)) / (sum(truth.wall_s) / sum(truth.sim_s)):.2f}x")
    period = [w / (s * camera.rate_hz) for w, s in zip(truth.wall_s, truth.sim_s)]
    out = [
        Result(f"{camera_stack}: successes of {n}", sum(seen.success), "episodes", sum(truth.success),
               "ground-truth stack", sum(seen.success) / max(sum(truth.success), 1),
               note=f"same trials and seeds; ground truth failed {'; '.join(truth.failures) or 'none'}; camera failed {failures}"),
        Result(f"{camera_stack}: mean simulated s", _mean(seen.sim_s), "s", _mean(truth.sim_s), "ground-truth stack",
               _mean(seen.sim_s) / _mean(truth.sim_s), note="every episode, failed ones too"),
        Result(f"{camera_stack}: mean decisions", _mean(seen.decisions), "steps", _mean(truth.decisions),
               "ground-truth stack", _mean(seen.decisions) / _mean(truth.decisions)),
        wall,
    ]
    for label, samples in (("render", found.render_s), ("detect", found.detect_s)):
        out.append(Result(f"{robot}: camera {label} per frame", median(samples) * 1e3, "ms", median(period) * 1e3,
                          f"ground-truth stack per {1 / camera.rate_hz:g} s simulated",
                          median(samples) / median(period),
                          note=f"{camera.width}x{camera.height}, {len(samples)} frames, p25-p75 "
                               f"{percentile(samples, 25) * 1e3:.1f}-{percentile(samples, 75) * 1e3:.1f} ms"))
    return out


def run() -> list[Result]:
    from agentpkg.runtime.vision.camera_file import load_camera

    camera = load_camera("realsense_d435")
    results: list[Result] = []
    with home_with_agents(AGENTS):
        for robot in ROBOTS:
            ground, camera_stack = f"{robot}_stack", f"{robot}_camera_stack"
            found = _detection(robot, ground, camera)
            results += _detection_results(robot, found)
            truth, seen, runs = _stacking(robot, ground, camera_stack)
            results += _stacking_results(robot, camera_stack, truth, seen, camera, found)
            if robot == ROBOTS[0]:
                results.append(_gif_cost(camera_stack, runs[0]))
    return results
