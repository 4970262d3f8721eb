"""Perturbations of a run (`runtime run --perturb`, `runtime perturb`): parsing, seeded streams, hooks.

A perturbation set is `KEY=VALUE,...` over the keys in `KEYS` (docs/robustness.md says what each
does and the standard levels). `resolve` validates it strictly and fills in the defaults; the
resolved set and the run's seed go into the report, so `runtime run --from-report` reproduces it.

`prepare(built, perturbations)` applies what is fixed for the whole run (cube mass and friction
as world parameters, perception's camera noise) and returns the `Hooks` the scheduler uses, or
None when nothing perturbs the messages or the world: an unperturbed run takes the plain path and
pays nothing. The hooks:

- `PerturbedPlan` gives every wire (and every trigger) its own latched value, so a wire can lag
  or lose a message without touching the others; its quiet runs end where a delayed message
  arrives, so the world never steps on an input it should already have;
- `PerturbedBus` adds the observation noise to the world's messages, drops each message on each
  wire with probability `drop`, and delays the messages from and to the world by the latency;
- `Push` moves one resting cube mid-episode (called by the world at its sensor rate);
- `CameraDraw` sets, before each episode, the light and image noise the world's camera renders
  with and where the camera really is (moved and turned off its file's pose, while the camera
  node keeps believing the file): the camera keys apply only to a world that has a camera.

Each episode draws its streams from its own seed (`Episode.seed`), one stream per purpose, so a
perturbed run is as reproducible as a plain one, and adding one perturbation does not change the
draws of another.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from agentpkg.manifests.errors import ConfigError, did_you_mean
from agentpkg.manifests.identifiers import show
from agentpkg.manifests.numbers import parse_float
from agentpkg.manifests.stack import WORLD
from agentpkg.runtime.nodes.base import Episode
from agentpkg.runtime.scheduler import Bus, Key, TickPlan, check_value


@dataclass(frozen=True)
class KeySpec:
    default: float
    low: float
    high: float
    unit: str
    means: str


KEYS: dict[str, KeySpec] = {
    "obs_noise": KeySpec(0.0, 0.0, 20.0, "x training noise",
                         "observation noise: K times the reach agent's training noise on each observed port"),
    "latency_ms": KeySpec(0.0, 0.0, 500.0, "ms", "added latency of the world's state to the nodes and of the "
                                                 "commands to the world (rounded up to physics ticks)"),
    "drop": KeySpec(0.0, 0.0, 0.5, "probability", "each message on each wire lost with this probability"),
    "cube_mass": KeySpec(1.0, 0.1, 10.0, "x", "cube mass multiplier"),
    "cube_friction": KeySpec(1.0, 0.1, 3.0, "x", "cube lateral friction multiplier"),
    "push": KeySpec(0.0, 0.0, 0.2, "m", "one resting cube moved this far mid-episode"),
    "light": KeySpec(1.0, 0.0, 3.0, "x", "the room's light (the lamp and the ambient light) times this"),
    "light_elevation_deg": KeySpec(0.0, 0.0, 90.0, "deg", "the lamp this high above the table, from a side "
                                                          "drawn per episode (0: the lab's lamp)"),
    "image_noise": KeySpec(0.0, 0.0, 100.0, "levels", "Gaussian noise on each colour pixel (std, 0..255 levels)"),
    "camera_offset_mm": KeySpec(0.0, 0.0, 200.0, "mm", "the camera this far off its file's position (a direction "
                                                       "drawn per episode); the camera node keeps the file's"),
    "camera_tilt_deg": KeySpec(0.0, 0.0, 20.0, "deg", "the camera's view turned this far off its file's (a direction "
                                                      "drawn per episode); the camera node keeps the file's"),
}
CAMERA_KEYS = ("light", "light_elevation_deg", "image_noise", "camera_offset_mm", "camera_tilt_deg")
# The suite's standard levels (`runtime perturb`), each alone, then noise and latency together; the
# camera keys only for a stack whose world has a camera (`has_camera`).
STANDARD = {"obs_noise": 2.0, "latency_ms": 25.0, "drop": 0.05, "cube_mass": 1.5, "cube_friction": 0.7,
            "push": 0.04, "light": 0.3, "light_elevation_deg": 10.0, "image_noise": 10.0, "camera_offset_mm": 10.0,
            "camera_tilt_deg": 1.0}
# The reach agent's training noise per observed port: `randomization.<key>` in its manifest's
# hyperparameters (runtime.robots.reach_sim.Randomization), with that class's defaults for an
# agent that does not record it (an IK low level, an agent trained elsewhere).
PORT_NOISE = {"joint_positions": "noise_q", "joint_velocities": "noise_qd", "tcp_position": "noise_tcp",
              "tcp_z_axis": "noise_z", "dt": "noise_dt"}
PUSH_WINDOW_S = (1.0, 6.0)  # when a push may happen (drawn per episode), sim s: early, so nearly every
# episode has a moment with a cube to push before the tower takes the last one (episodes last ~15 s)
PUSH_EDGE_M = 0.03  # a pushed cube stays within a pitch + this of the workspace centre (the middle's
# aimed descents reach that far: its align_max_m)
PUSH_CLEAR_M = 0.12  # a pushed cube is this far (xy) from the TCP before and after the push, unless
PUSH_ABOVE_M = 0.10  # the TCP is this high above the cube tops (the fingers cannot be in the way)


def parse(text: str) -> dict[str, float]:
    """`"obs_noise=2,latency_ms=25"` -> {"obs_noise": 2.0, "latency_ms": 25.0}, strictly checked."""
    given: dict[str, float] = {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        key, sep, raw = (s.strip() for s in item.partition("="))
        if not sep:
            raise ConfigError(f"--perturb: '{item}' is not KEY=VALUE",
                              hint=f"Write e.g. --perturb obs_noise=2,latency_ms=25; keys: {', '.join(KEYS)}.")
        if key in given:
            raise ConfigError(f"--perturb: '{key}' is given twice")
        _known(key)
        try:
            given[key] = parse_float(raw)
        except ValueError as error:
            spec = KEYS[key]
            raise ConfigError(f"--perturb {key}: {error}; {key} takes a number in [{spec.low:g}, {spec.high:g}] "
                              f"({spec.unit}: {spec.means})") from None
    return resolve(given)


def _known(key: object) -> None:
    if key not in KEYS:
        raise ConfigError(f"--perturb: unknown key '{show(key)}'{did_you_mean(str(key), KEYS)}",
                          hint=f"Known keys: {', '.join(KEYS)} (docs/robustness.md).")


def resolve(given: dict) -> dict[str, float]:
    """Every key with its value (the defaults filled in), or a ConfigError naming the key and its range."""
    resolved = {key: spec.default for key, spec in KEYS.items()}
    for key, value in given.items():
        _known(key)
        spec = KEYS[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not spec.low <= value <= spec.high:
            raise ConfigError(f"--perturb {key}={value!r}: must be a number in [{spec.low:g}, {spec.high:g}] "
                              f"({spec.unit}: {spec.means})")
        resolved[key] = float(value)
    return resolved


def describe(perturbations: dict[str, float]) -> str:
    """The keys that differ from their defaults, as `--perturb` takes them ('none' when none do)."""
    changed = [f"{k}={v:g}" for k, v in perturbations.items() if v != KEYS[k].default]
    return ",".join(changed) or "none"


def has_camera(stack_spec) -> bool:
    """Whether a stack's world renders a camera (the PyBullet world's `params.camera`)."""
    return bool(stack_spec.world.params.get("camera"))


def latency_ticks(latency_ms: float, physics_hz: float) -> int:
    # rounded up: a 25 ms latency at 240 Hz is 6 ticks (25 ms), 10 ms is 3 ticks (12.5 ms)
    return math.ceil(latency_ms / 1000.0 * physics_hz - 1e-9)


def training_noise(built) -> dict[str, float]:
    """Per world output port, the training noise of the reach agent that observes it (std)."""
    from agentpkg.runtime.robots.reach_sim import Randomization

    nominal = Randomization()
    noise: dict[str, float] = {}
    for wire in built.stack.wires:
        (src, port), (dst, dst_port) = wire.src, wire.dst
        if src != WORLD or dst_port not in PORT_NOISE:
            continue
        agent = built.agents.get(dst)
        recorded = agent.manifest.training.hyperparameters if agent is not None and agent.manifest.training else {}
        field = PORT_NOISE[dst_port]
        value = recorded.get(f"randomization.{field}", getattr(nominal, field))
        noise[port] = max(noise.get(port, 0.0), float(value))
    return noise


@dataclass
class Hooks:
    """What a perturbed run changes per episode; `record()` says it for the report."""

    perturbations: dict[str, float]
    latency: int  # ticks, each way
    noise: dict[str, float]  # world port -> std added to each of its messages
    world: object
    bus: "PerturbedBus | None" = None
    push: "Push | None" = None
    camera: "CameraDraw | None" = None
    camera_record: dict | None = None

    def plan(self, stack) -> "PerturbedPlan":
        return PerturbedPlan(stack, self)

    def begin(self, episode: Episode, scheduler) -> "PerturbedBus":
        """The episode's bus (its own drop and noise streams) and push, before the world resets."""
        self.bus = PerturbedBus(scheduler.checks, scheduler.plan.routes, self, episode.seed)
        scheduler.plan.bus = self.bus
        if self.perturbations["push"] > 0:
            self.push = Push(self.perturbations["push"], np.random.default_rng([episode.seed, 0x9054]))
            self.world.push = self.push
        if self.camera is not None:
            self.camera_record = self.camera.mount(self.world, episode.seed)
        return self.bus

    def episode_record(self) -> dict:
        """This episode's perturbation facts: messages sent and dropped on the wires, the push."""
        out: dict = {}
        if self.bus is not None:
            out.update(messages=self.bus.sent, dropped=self.bus.dropped)
        if self.push is not None:
            out["push"] = self.push.record
        if self.camera_record:
            out["camera"] = self.camera_record
        return out


def prepare(built, perturbations: dict[str, float]) -> tuple[Hooks | None, dict]:
    """Applies the run-wide perturbations to the built stack; (hooks or None, the derived facts)."""
    P = perturbations
    world = built.world
    derived: dict = {}
    if P["cube_mass"] != 1.0 or P["cube_friction"] != 1.0:
        if not hasattr(world, "push"):  # the PyBullet world's hook: a world with cubes
            raise ConfigError(f"--perturb cube_mass / cube_friction need a physics world, not '{built.stack.world.kind}'")
        from agentpkg.runtime.worlds import scene

        base_mass = world.params["cube_mass"] or scene.cube_mass(world.workspace.cube_size)
        world.params["cube_mass"] = base_mass * P["cube_mass"]
        world.params["cube_friction"] = world.params["cube_friction"] * P["cube_friction"]
        derived.update(cube_mass_kg=round(world.params["cube_mass"], 6),
                       cube_friction=round(world.params["cube_friction"], 6))
    if P["push"] > 0 and not hasattr(world, "push"):
        raise ConfigError(f"--perturb push needs a physics world, not '{built.stack.world.kind}'")
    if P["drop"] > 0 and "time_limit_s" not in getattr(world, "params", {}):
        # the grid world ends an episode only on its decisions: one lost message would stall it forever
        raise ConfigError(f"--perturb drop needs a world that ends its episodes on time (a PyBullet world's "
                          f"time_limit_s), not '{built.stack.world.kind}'")
    noise: dict[str, float] = {}
    if P["obs_noise"] > 0:
        noise = {port: std * P["obs_noise"] for port, std in training_noise(built).items()}
        for name, node in built.nodes.items():
            if built.stack.nodes[name].logic == "perception":
                # the camera's configured noise is its nominal level; obs_noise never makes it quieter
                node.params["noise_m"] = node.params["noise_m"] * max(1.0, P["obs_noise"])
                derived.setdefault("perception_noise_m", {})[name] = node.params["noise_m"]
        derived["noise"] = {port: round(std, 9) for port, std in noise.items()}
    latency = latency_ticks(P["latency_ms"], built.stack.world.physics_hz)
    if P["latency_ms"] > 0:
        derived["latency_ticks"] = latency
    camera = _camera_draw(built, P)
    if camera is not None and P["light"] != 1.0:
        derived["camera_light"] = {"brightness": camera.look.brightness, "ambient": camera.look.ambient}
    if not (noise or latency or P["drop"] > 0 or P["push"] > 0 or camera is not None):
        return None, derived
    return Hooks(P, latency, noise, world, camera=camera), derived


def _camera_draw(built, P: dict[str, float]) -> "CameraDraw | None":
    """The camera perturbation of the run, None without one; refused for a world without a camera."""
    asked = [f"{key}={P[key]:g}" for key in CAMERA_KEYS if P[key] != KEYS[key].default]
    if not asked:
        return None
    camera = getattr(built.world, "camera", None)
    if camera is None or not hasattr(built.world, "mounted"):
        raise ConfigError(f"--perturb {','.join(asked)}: the world of stack '{built.stack.name}' ("
                          f"'{built.stack.world.kind}') renders no camera, so no node would see the light, the "
                          "image noise or the camera's pose",
                          hint="The camera keys apply to a stack whose world has a camera (the PyBullet world's "
                               "params.camera, as in examples/panda_camera_stack.toml); leave them out here.")
    return CameraDraw(P, camera)


class PerturbedPlan(TickPlan):
    """The tick plan with a latch per wire and per trigger: `routes[key]` lists, for each output
    port, the (route key, delay in ticks) of every wire and trigger it feeds."""

    def __init__(self, stack, hooks: Hooks):
        super().__init__(stack)
        self.bus: PerturbedBus | None = None
        self.routes: dict[Key, list[tuple[Key, int]]] = {}

        def route(source: Key, dst: str, label: str) -> Key:
            # a 2-tuple whose first item is still the source node (quiet_ticks reads it)
            key = (source[0], f"{source[1]}>{dst}{label}")
            delay = hooks.latency if WORLD in (source[0], dst) else 0
            self.routes.setdefault(source, []).append((key, delay))
            return key

        for slot in [self.world_slot, *self.slots]:
            slot.wires = [(port, route(source, slot.name, "")) for port, source in slot.wires]
            if slot.trigger is not None:
                slot.trigger = route(slot.trigger, slot.name, "#trigger")

    def quiet_ticks(self, tick: int, limit: int = 240) -> int:
        n = super().quiet_ticks(tick, limit)
        if self.bus is not None and self.bus.pending:
            n = min(n, max(1, self.bus.pending[0][0] - tick))
        return n


class PerturbedBus(Bus):
    """A bus whose messages travel their wires with noise, loss and latency.

    `publish` checks a value against its port as the plain bus does, then, per wire, drops it or
    queues it for its delivery tick; setting `now` (the scheduler does at every tick) delivers
    everything due by then, stamped with that tick.
    """

    def __init__(self, checks, routes: dict[Key, list[tuple[Key, int]]], hooks: Hooks, seed: int):
        self.pending: list[tuple[int, int, Key, np.ndarray]] = []
        self._now = 0
        super().__init__(checks)
        self.routes = routes
        self.noise = hooks.noise
        self.drop = hooks.perturbations["drop"]
        self.drop_rng = np.random.default_rng([seed, 0xD809])
        self.noise_rng = np.random.default_rng([seed, 0x0B5E])
        self.sent = self.dropped = self._order = 0

    @property
    def now(self) -> int:
        return self._now

    @now.setter
    def now(self, tick: int) -> None:
        self._now = tick
        while self.pending and self.pending[0][0] <= tick:
            _, _, key, value = heapq.heappop(self.pending)
            self._deliver(key, value)

    def _deliver(self, key: Key, value: np.ndarray) -> None:
        self.values[key] = value
        self.seq[key] = self.seq.get(key, 0) + 1
        self.tick[key] = self._now

    def publish(self, node: str, outputs: dict[str, np.ndarray]) -> None:
        for port, value in outputs.items():
            key = (node, port)
            value = check_value(node, port, value, self.checks[key])
            std = self.noise.get(port) if node == WORLD else None
            if std:
                noisy = value + self.noise_rng.normal(0.0, std, value.shape)
                if port == "tcp_z_axis":  # a direction, normalised after the noise as in training
                    noisy = noisy / np.linalg.norm(noisy)
                value = noisy.astype(value.dtype)
            for route, delay in self.routes.get(key, ()):
                self.sent += 1
                if self.drop and self.drop_rng.random() < self.drop:
                    self.dropped += 1
                elif delay:
                    self._order += 1  # FIFO among messages due at the same tick
                    heapq.heappush(self.pending, (self._now + delay, self._order, route, value))
                else:
                    self._deliver(route, value)


class Push:
    """Moves one resting cube by `distance` (m) once, at a drawn time while the gripper holds nothing.

    Which cube: one on the table with nothing on it, not in a goal cell (the grid cannot show a
    cube pushed within its cell, so nothing would tell the high level to fix a goal cell), and at
    least PUSH_CLEAR_M from the TCP (unless the TCP is PUSH_ABOVE_M above the cube tops); where:
    along a drawn grid axis (+-r, +-c), to a spot still over the grid and clear of the other cubes
    and the TCP. The cube is set there at rest. A push
    of a pitch or more puts it in a neighbouring cell (perception's grid changes and the high
    level re-plans); a few cm leave it off-centre in its cell (the middle level grasps it where it
    is). If no cube qualifies until the episode ends, nothing is pushed (`record` says so).
    """

    def __init__(self, distance: float, rng: np.random.Generator):
        self.distance = distance
        self.rng = rng
        self.at_s = float(rng.uniform(*PUSH_WINDOW_S))
        self.record: dict = {"at_s": None, "cube": None, "from": None, "to": None}
        self.done = False

    def __call__(self, world) -> None:
        if self.done or world.time < self.at_s or world.closed or world.holding is not None:
            return
        from agentpkg.runtime.robots.sim import p

        ws = world.workspace
        c = world.client
        cubes = np.array([world.frames.to_base(p.getBasePositionAndOrientation(b, physicsClientId=c)[0])
                          for b in world.cubes])
        tcp = np.asarray(world.sim.tcp_pose()[0])
        above = tcp[2] >= ws.cube_size + PUSH_ABOVE_M
        goal_columns = {(r, cc) for r, cc, h in world.episode.trial.goal_cells if h == 0}
        half = ws.pitch + PUSH_EDGE_M
        directions = np.array([(1, 0), (-1, 0), (0, 1), (0, -1)], dtype=float)
        for i in self.rng.permutation(len(cubes)):
            xyz = cubes[i]
            others = np.delete(cubes, i, axis=0)
            stacked = np.hypot(*(others[:, :2] - xyz[:2]).T) < ws.cube_size
            cell = (round((xyz[0] - ws.center[0]) / ws.pitch) + 1, round((xyz[1] - ws.center[1]) / ws.pitch) + 1)
            if xyz[2] > ws.cube_size or stacked.any() or cell in goal_columns \
                    or (not above and np.hypot(*(tcp[:2] - xyz[:2])) < PUSH_CLEAR_M):
                continue
            for d in directions[self.rng.permutation(4)]:
                to = xyz[:2] + d * self.distance
                if np.any(np.abs(to - np.asarray(ws.center)) > half):
                    continue
                if np.any(np.hypot(*(others[:, :2] - to).T) < ws.cube_size * 1.5) \
                        or (not above and np.hypot(*(tcp[:2] - to)) < PUSH_CLEAR_M):
                    continue
                body = world.cubes[i]
                orn = p.getBasePositionAndOrientation(body, physicsClientId=c)[1]
                p.resetBasePositionAndOrientation(body, world.frames.to_world((to[0], to[1], xyz[2])), orn,
                                                  physicsClientId=c)
                p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
                self.record = {"at_s": round(world.time, 4), "cube": int(i),
                               "from": [round(float(v), 4) for v in xyz[:2]],
                               "to": [round(float(v), 4) for v in to]}
                self.done = True
                return


class CameraDraw:
    """The camera's light, image noise and mounting for each episode, drawn from its seed.

    `light` scales the lamp's brightness and the ambient light of the default `Look`;
    `light_elevation_deg` puts the lamp that high above the table at an azimuth drawn per episode;
    `image_noise` is the std of the colour pixels' noise. `camera_offset_mm` moves the camera (and
    the point it looks at) that far along a drawn direction; `camera_tilt_deg` turns its optical
    axis that far towards a drawn direction in the image, the horizon kept level (the camera file's
    `up`). The world renders through the moved camera; the camera node keeps its file's pose.
    """

    def __init__(self, P: dict[str, float], camera):
        from agentpkg.runtime.vision.render import Look

        nominal = Look()
        self.look = Look(light_direction=nominal.light_direction, brightness=nominal.brightness * P["light"],
                         ambient=nominal.ambient * P["light"], image_noise=P["image_noise"])
        self.elevation = math.radians(P["light_elevation_deg"])
        self.offset = P["camera_offset_mm"] / 1000.0
        self.tilt = math.radians(P["camera_tilt_deg"])
        self.camera = camera

    def mount(self, world, seed: int) -> dict:
        """Sets the world's `look` and `mounted` camera for the episode of `seed`; what was drawn."""
        from dataclasses import replace

        record: dict = {}
        look = self.look
        if self.elevation:
            azimuth = float(np.random.default_rng([seed, 0x11A7]).uniform(0.0, 2 * math.pi))
            e = self.elevation
            look = replace(look, light_direction=(math.cos(e) * math.cos(azimuth), math.cos(e) * math.sin(azimuth),
                                                  math.sin(e)))
            record["light_azimuth_deg"] = round(math.degrees(azimuth), 3)
        world.look = look
        world.mounted = self.mounted(seed)
        if world.mounted is not None:
            record.update(position=[round(float(v), 6) for v in world.mounted.position],
                          look_at=[round(float(v), 6) for v in world.mounted.spec.pose.look_at])
        return record

    def mounted(self, seed: int):
        """The camera where it really is in the episode of `seed` (None: where its file says)."""
        if not (self.offset or self.tilt):
            return None
        cam = self.camera
        position = cam.position.copy()
        ahead = np.subtract(cam.spec.pose.look_at, cam.position)
        if self.offset:
            direction = np.random.default_rng([seed, 0x0FF5]).normal(size=3)
            position = position + self.offset * direction / np.linalg.norm(direction)
        if self.tilt:
            towards = float(np.random.default_rng([seed, 0x7117]).uniform(0.0, 2 * math.pi))
            side = math.cos(towards) * cam.R[:, 0] + math.sin(towards) * cam.R[:, 1]
            ahead = np.linalg.norm(ahead) * (math.cos(self.tilt) * cam.R[:, 2] + math.sin(self.tilt) * side)
        return cam.moved(position, position + ahead)
