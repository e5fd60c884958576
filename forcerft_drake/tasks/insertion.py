"""What plug insertion and ring-on-peg share: a held object that must go down over or into a
fixture with sub-millimetre to millimetre clearance, then be released (R28).

The scripted controllers see what a real set-up would: the measured TCP state, the wrist
wrench, and a *noisy* initial perception of the fixture pose and of the object's pose in the
grasp (``InitialState.params['perceived']``). With clearances below the perception error the
first descent usually lands on the rim; the expert then finds the opening with a force-regulated
spiral search and complies to side forces while inserting. The nominal controller uses the same
perception and the same waypoints but never reads the wrench.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from forcerft_drake.stations.kinematics import pose_to_vector, vector_to_pose
from forcerft_drake.tasks.base import ScriptedController

APPROACH_HEIGHT = 0.03  # m above the entry, where the descent starts
MAX_STEP = 0.015  # m per 0.1 s decision: 15 cm/s, smooth enough to record
# rad per decision at least, while the approach turns the tool (ring: by the grasp's tilt).
MIN_TURN_STEP = 0.05
# The plug turns to the opening's yaw only once it hovers over the socket, with nothing
# else moving: there the socket is centred and about 1.4x wider in the wrist image than from
# the start pose (40 against 28 pixels, seed 1009), so the demonstrated turn (R7) is a
# phase of its own, seen from where the misalignment shows best, rather than a small part
# of every approach step. At most ALIGN_STEP a decision, so a demonstration shows the turn
# over several frames, and until the measured yaw is within ALIGNED.
ALIGN_STEP = 0.05  # rad per decision
ALIGNED = np.deg2rad(0.5)
ALIGN_TIMEOUT = 3.0  # s: the station's rotational lag never holds the descent back longer
# Where the plug's turn happens in the demonstrations (R7): "hover" (above) or "start": in
# place at the initial pose,
# before any translation. A prior sees its own states there exactly as the demonstrations
# did (the initial-state distribution), where the hover point is reached on the prior's own,
# off-demonstration approach; docs/prior.md, "Session 24".
TURN_AT = ("hover", "start")
# With ``skip_turn`` the expert skips the hover turn, descends misaligned until it touches
# the socket top (where the priors fail, docs/prior.md "Session 24"), lifts by LIFT and
# turns there in place, then descends again: demonstrations of the recovery from that state
# (noise injected into the demonstrator, DART-style; the skipped turn is in the labels too).
LIFT = 0.003  # m above the touch
# Where that recovery turn is made instead (``recover_height``, scenario key
# expert.recover_height): m above the touch; negative presses the plug into the socket top
# (about 1 N a mm at the station's 1000 N/m), so that the demonstrations hold the state a
# prior fails in, pressing misaligned on the top (docs/prior.md, "Session 25").
RECOVER_HEIGHTS = (-0.006, 0.01)  # m, the range a scenario may set
# With a ``miss`` offset the expert aims its hover point and its descent that far off the
# perceived axis, touches the fixture's top (the plug the socket's, the ring the peg's: both
# are wider than MISS_RADII's top), and recovers from there: at ``recover_height`` above the
# touch it moves to the axis at RECENTER_STEP a decision, then descends as usual. The
# priors' ring-on-peg failures rest on the peg top 5-30 mm off its axis and slide off it,
# where no demonstration has been (docs/prior.md, "Session 26"); DART-style noise again, the
# missed approach marked not imitable.
MISS_RADII = (0.003, 0.03)  # m: the offsets a scenario may ask for (expert.miss_radius)
MISS_RADIUS = 0.02  # m, expert.miss_radius's default
RECENTER_STEP = 0.0015  # m per decision (1.5 cm/s), pressed or not
DESCENT_STEP = 0.002  # m per decision near contact (2 cm/s)
CONTACT_FORCE = 4.0  # N of +z reaction that means "touching"
SEARCH_PRESS = (2.5, 7.0)  # N band the spiral search keeps the press force in
SEARCH_SPEED = 0.0015  # m of arc per decision
RELEASE_WIDTH = 0.075


def sample_miss(seed: int, probability: float, radius: float):
    """The xy offset (m) of the expert's deliberately missed approach in episode ``seed``,
    or None: with ``probability``, uniform in direction, its length uniform between
    MISS_RADII's low end and ``radius``. The draw depends on the seed alone, so a
    collection's episodes are reproducible."""
    rng = np.random.default_rng([seed, 25])
    if not rng.random() < probability:
        return None
    r = float(rng.uniform(MISS_RADII[0], radius))
    angle = float(rng.uniform(-np.pi, np.pi))
    return [r * np.cos(angle), r * np.sin(angle)]


def grasp_transform(params: dict) -> RigidTransform:
    """X_TCP_object from grasp offsets (dx along the pads, dz along the fingers, tilt about
    the closing axis) and the object's reference depth below the TCP."""
    return RigidTransform(RotationMatrix.MakeYRotation(params["tilt"]),
                          [params["dx"], 0.0, params["depth"] + params["dz"]])


def sample_grasp(rng, depth: float, dz: float = 0.003) -> dict:
    return {"dx": float(rng.uniform(-0.003, 0.003)), "dz": float(rng.uniform(-dz, dz)),
            "tilt": float(np.deg2rad(rng.uniform(-1.5, 1.5))), "depth": depth}


def perceive_grasp(rng, grasp: dict) -> dict:
    """The controllers' estimate of the in-hand pose: 0.5 mm / 0.3 deg error."""
    return {"dx": grasp["dx"] + float(rng.normal(0, 0.0005)),
            "dz": grasp["dz"] + float(rng.normal(0, 0.0005)),
            "tilt": grasp["tilt"] + float(np.deg2rad(rng.normal(0, 0.3))),
            "depth": grasp["depth"]}


FIXTURE_ERROR = 0.0025  # m, 1 sigma per axis: several times the plug's 0.5 mm clearance


def perceive_fixture(rng, fixture: list[float], sigma_xy: float = FIXTURE_ERROR) -> list[float]:
    """A camera-grade estimate of the opening: 2.5 mm (clipped at 6 mm) and 0.5 deg; several
    times the clearance, so the first descent usually meets the rim. Any ``sigma_xy`` makes
    the same draws, so the rest of the initial state does not depend on it."""
    err = np.clip(rng.normal(0, sigma_xy, 2), -0.006, 0.006)
    return [fixture[0] + float(err[0]), fixture[1] + float(err[1]), fixture[2],
            fixture[3] + float(np.deg2rad(rng.normal(0, 0.5)))]


def held_object_pose(tcp_pose, grasp: dict, half_length: float) -> list[float]:
    """World pose (x y z r p y) of an object held with ``grasp`` whose body origin lies
    ``half_length`` above its reference (bottom) point."""
    X = (vector_to_pose(tcp_pose) @ grasp_transform(grasp)
         @ RigidTransform([0, 0, -half_length]))
    return pose_to_vector(X).tolist()


def down_pose(xyz, yaw: float) -> RigidTransform:
    """Object frame upright in world (its z down, like the TCP's), rotated by yaw."""
    return RigidTransform(RollPitchYaw(np.pi, 0.0, yaw), xyz)


class InsertionController(ScriptedController):
    """Scripted insertion; ``use_force=False`` is the nominal baseline (no force feedback).

    The object's reference point (its bottom centre) is driven to ``goal`` (the bottom of the
    hole, or the peg base), entering through the opening at height ``entry_z``. ``symmetry``
    is the object's rotational symmetry about the vertical (4 for a square plug, 0 for a ring).
    """

    def __init__(self, init, use_force: bool, symmetry: int, release_width: float = 0.075,
                 settle_time: float = 3.0, turn_at: str = "hover", skip_turn: bool = False,
                 recover_height: float = LIFT, miss=None):
        super().__init__(init)
        self.use_force = use_force
        perceived = init.params["perceived"]
        self.X_tcp_obj = grasp_transform(perceived["grasp"])
        fixture = np.asarray(perceived["fixture"])  # x y z(entry top) yaw of the opening
        self.goal_xy = fixture[:2]
        self.entry_z = fixture[2]
        self.goal_z = init.params["goal_depth_z"] + fixture[2] - init.params["entry_z"]
        self.yaw = self._closest_yaw(fixture[3], init.tcp_pose[5], symmetry)
        if turn_at not in TURN_AT:
            raise ValueError(f"turn_at {turn_at!r} is not one of {', '.join(TURN_AT)}")
        self.turn_at = turn_at
        self.skip_turn = skip_turn
        self.recover_height = recover_height
        # m, the xy offset of a deliberately missed hover point (sample_miss), or None.
        self.miss = None if miss is None else np.asarray(miss, dtype=float)
        self.approach_yaw = init.tcp_pose[5]  # held until it hovers over the socket
        self.release_width = release_width
        self.settle_time = settle_time

    @staticmethod
    def _closest_yaw(fixture_yaw: float, current_yaw: float, symmetry: int) -> float:
        if symmetry == 0:
            return current_yaw
        step = 2 * np.pi / symmetry
        k = np.round((current_yaw - fixture_yaw) / step)
        return fixture_yaw + k * step

    def tcp_for(self, obj_xyz, yaw: float | None = None) -> RigidTransform:
        return down_pose(obj_xyz, self.yaw if yaw is None else yaw) @ self.X_tcp_obj.inverse()

    def obj_from_tcp(self, s) -> np.ndarray:
        return (vector_to_pose(s[:6]) @ self.X_tcp_obj).translation()

    def _toward(self, s, goal_tcp: RigidTransform, step: float) -> RigidTransform:
        """Bounded step from the measured pose to the goal (commands stay continuous).

        The tool turns the same fraction of its remaining angle as it moves of its remaining
        distance (at least MIN_TURN_STEP a decision), so it meets the goal's rotation when it
        arrives rather than in one jump."""
        p = s[:3]
        d = goal_tcp.translation() - p
        n = np.linalg.norm(d)
        fraction = 1.0 if n <= step else step / n
        d *= fraction
        R_now = vector_to_pose(s[:6]).rotation()
        turn = (goal_tcp.rotation() @ R_now.inverse()).ToAngleAxis()
        angle = turn.angle()
        if angle > 1e-9:
            fraction = max(fraction, MIN_TURN_STEP / angle)
        if fraction >= 1.0:
            return RigidTransform(goal_tcp.rotation(), p + d)
        partial = RotationMatrix(AngleAxis(fraction * angle, turn.axis()))
        return RigidTransform(partial @ R_now, p + d)

    def _turn_in_place(self, t, s, goal: RigidTransform, memory) -> RigidTransform | None:
        """One turn step toward ``goal``'s rotation at ``goal``'s position, at most
        ALIGN_STEP; None once within ALIGNED or after ALIGN_TIMEOUT in the phase."""
        R_now = vector_to_pose(s[:6]).rotation()
        turn = (goal.rotation() @ R_now.inverse()).ToAngleAxis()
        if turn.angle() < ALIGNED or t - memory["t_phase"] > ALIGN_TIMEOUT:
            return None
        step = RotationMatrix(AngleAxis(min(ALIGN_STEP, turn.angle()), turn.axis()))
        return RigidTransform(step @ R_now, goal.translation())

    def imitable(self, memory: dict) -> bool:
        """Not the misaligned descent of a skipped turn (``skip_turn``), nor a missed
        approach (``miss``): the noise that brings the object to the fixture's top
        misaligned or off its axis. The recovery from there is imitable."""
        if memory.get("missed", self.miss is not None):  # (empty before the first decision)
            return False
        return not (memory.get("phase") == "descend" and memory.get("misaligned", False))

    def decide(self, t, s, w, memory, context):
        if "phase" not in memory:
            turns_first = self.turn_at == "start" and self.yaw != self.approach_yaw
            memory.update(phase="turn" if turns_first else "approach", t_phase=t,
                          approach_yaw=self.approach_yaw, missed=self.miss is not None)
        phase = memory["phase"]
        obj = self.obj_from_tcp(s)
        fz = w[2]
        closed = self.init.gripper_command
        missed = memory.get("missed", False)
        aim_xy = self.goal_xy + self.miss if missed else self.goal_xy
        hover = np.array([*aim_xy, self.entry_z + APPROACH_HEIGHT])
        if phase == "turn":
            at = memory.setdefault("turn_xyz", [float(v) for v in s[:3]])
            goal = RigidTransform(self.tcp_for(hover).rotation(), at)
            step = self._turn_in_place(t, s, goal, memory)
            if step is not None:
                return step, closed
            memory.update(phase="approach", approach_yaw=self.yaw)
            return goal, closed
        approach_yaw = memory.get("approach_yaw", self.approach_yaw)
        if phase == "approach":
            target = self._toward(s, self.tcp_for(hover, approach_yaw), MAX_STEP)
            if np.linalg.norm(obj - hover) < 0.002:
                # A ring (symmetry 0) keeps its yaw, so it descends at once, as before.
                aligned = self.yaw == approach_yaw
                skip = not aligned and self.skip_turn and self.use_force
                memory.update(phase="descend" if aligned or skip else "align",
                              z_cmd=float(hover[2]), t_phase=t)
                if skip:
                    memory["misaligned"] = True
            return target, closed
        if phase == "align":
            goal = self.tcp_for(hover)
            step = self._turn_in_place(t, s, goal, memory)
            if step is not None:
                return step, closed
            memory.update(phase="descend", t_phase=t)
            return goal, closed
        if phase == "descend":
            z_cmd = memory["z_cmd"] - DESCENT_STEP
            floor = self.goal_z - 0.004
            memory["z_cmd"] = z_cmd = max(z_cmd, floor)
            misaligned = memory.get("misaligned", False)
            target = self.tcp_for([*aim_xy, z_cmd], approach_yaw if misaligned else None)
            if self.use_force:
                if missed and fz > CONTACT_FORCE:
                    memory.update(phase="recenter", t_phase=t, missed=False,
                                  xy_cmd=[float(v) for v in obj[:2]], contact_z=float(obj[2]),
                                  z_hold=float(obj[2]) + self.recover_height)
                elif misaligned and fz > CONTACT_FORCE:
                    memory.update(phase="realign", t_phase=t,
                                  z_hold=float(obj[2]) + self.recover_height)
                elif obj[2] < self.entry_z - 0.004:
                    # A near miss may slide straight in: the rest is the usual insertion.
                    memory.update(phase="insert", t_phase=t, xy=list(self.goal_xy),
                                  best_z=float(obj[2]), t_progress=t, missed=False)
                elif fz > CONTACT_FORCE:
                    memory.update(phase="search", t_phase=t, theta=0.0,
                                  contact_z=float(obj[2]), press=0.006)
            elif t - memory["t_phase"] > self.settle_time:
                memory.update(phase="release", t_phase=t)
            return target, closed
        if phase == "realign":
            goal = self.tcp_for([*self.goal_xy, memory["z_hold"]])
            step = self._turn_in_place(t, s, goal, memory)
            if step is not None:
                return step, closed
            memory.update(phase="descend", t_phase=t, misaligned=False, z_cmd=memory["z_hold"])
            return goal, closed
        if phase == "recenter":
            return self._recenter(t, obj, memory, approach_yaw), closed
        if phase == "search":
            return self._search(t, obj, fz, memory), closed
        if phase == "insert":
            return self._insert(t, obj, w, memory), closed
        if phase == "release":
            if s[6] > self.release_width - 0.01 or t - memory["t_phase"] > 1.5:
                memory.update(phase="retreat", t_phase=t)
            return vector_to_pose(memory.setdefault("hold", list(s[:6]))), self.release_width
        # retreat: straight up
        hold = vector_to_pose(memory.get("hold", list(s[:6])))
        up = RigidTransform(hold.rotation(), hold.translation() + [0, 0, 0.06])
        return self._toward(s, up, 0.01), self.release_width

    def _recenter(self, t, obj, memory, approach_yaw) -> RigidTransform:
        """From the touch of a missed approach, back over the perceived axis at
        ``recover_height`` above the touch; where the object drops over the peg or into the
        opening on the way, it goes on as the search does when it finds the opening."""
        if obj[2] < memory["contact_z"] - 0.003:
            memory.update(phase="insert", t_phase=t, xy=list(obj[:2]), best_z=float(obj[2]),
                          t_progress=t)
            return self.tcp_for([*obj[:2], obj[2] - 0.004])
        xy = np.asarray(memory["xy_cmd"])
        d = self.goal_xy - xy
        n = float(np.linalg.norm(d))
        if n <= RECENTER_STEP:
            memory.update(phase="descend", t_phase=t, z_cmd=memory["z_hold"])
            xy = self.goal_xy
        else:
            xy = xy + d * (RECENTER_STEP / n)
        memory["xy_cmd"] = [float(v) for v in xy]
        yaw = approach_yaw if memory.get("misaligned", False) else None
        return self.tcp_for([*xy, memory["z_hold"]], yaw)

    def _search(self, t, obj, fz, memory) -> RigidTransform:
        """Archimedean spiral around the perceived opening, pressing within a force band."""
        if obj[2] < memory["contact_z"] - 0.003:
            memory.update(phase="insert", t_phase=t, xy=list(obj[:2]), best_z=float(obj[2]),
                          t_progress=t)
            return self.tcp_for([*obj[:2], obj[2] - 0.004])
        pitch = 0.0007  # m per turn, below twice the clearance
        theta = memory["theta"]
        r = pitch * theta / (2 * np.pi)
        theta += SEARCH_SPEED / max(r, 0.0008)
        if r > 0.009:  # searched the whole uncertainty disc: start over
            theta = 0.0
        memory["theta"] = theta
        r = pitch * theta / (2 * np.pi)
        if fz > SEARCH_PRESS[1]:
            memory["press"] = max(0.0, memory["press"] - 0.001)
        elif fz < SEARCH_PRESS[0]:
            memory["press"] = min(0.012, memory["press"] + 0.001)
        xy = self.goal_xy + r * np.array([np.cos(theta), np.sin(theta)])
        return self.tcp_for([*xy, memory["contact_z"] - memory["press"]])

    def _insert(self, t, obj, w, memory) -> RigidTransform:
        """Press down, moving with the side forces (admittance) so the walls guide the
        object; wiggle when progress stalls; release once at depth."""
        xy = np.asarray(memory["xy"]) + 2.0e-4 * np.clip(w[:2], -10, 10)
        memory["xy"] = list(xy)
        if obj[2] < memory["best_z"] - 0.0005:
            memory.update(best_z=float(obj[2]), t_progress=t)
        if obj[2] < self.goal_z + 0.0015:
            memory["at_depth"] = memory.get("at_depth", 0) + 1
            if memory["at_depth"] >= 3:
                memory.update(phase="release", t_phase=t)
        # Lead the object by at most 4 mm: a gentle press, and no impact when it bottoms out.
        z = max(self.goal_z - 0.005, obj[2] - 0.004)
        target = self.tcp_for([*xy, z])
        if t - memory["t_progress"] > 1.0:  # jammed: rock the object about its bottom
            angle = 0.02 * np.sin(2 * np.pi * (t - memory["t_progress"]) / 0.8)
            axis = RotationMatrix.MakeXRotation(angle) if int(t) % 2 else \
                RotationMatrix.MakeYRotation(angle)
            X = down_pose([*xy, z], self.yaw)
            X = RigidTransform(X.rotation() @ axis, X.translation())
            target = X @ self.X_tcp_obj.inverse()
        return target


def add_held_object_probe(builder, parts, body: str) -> dict:
    """Export the held object's privileged pose (``held_object_pose``) from the station."""
    from forcerft_drake.tasks.held_object_probe import HeldObjectProbe

    probe = builder.AddNamedSystem("held_object_probe", HeldObjectProbe(parts.plant, body))
    builder.Connect(parts.plant.get_body_poses_output_port(), probe.get_input_port())
    return {"held_object_pose": probe.get_output_port()}


def make_insertion_operator(init, fixture_xy_yaw, symmetry: int, tip_below_origin: float):
    from forcerft_drake.tasks.insertion_operator import InsertionOperator

    x, y, yaw = fixture_xy_yaw
    return InsertionOperator(np.r_[init.tcp_pose, init.gripper_command], [x, y],
                             init.params["entry_z"], init.params["goal_depth_z"], yaw,
                             symmetry, tip_below_origin)
