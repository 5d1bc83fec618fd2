"""Generated creatures with a body plan: labelled rigs of every category, for evaluating category inference.

:mod:`.clips` makes random trees with random bone directions (topology fixtures). The rigs here
are built like an artist's: named joints at plausible places (metres, Y up, facing +Z, identity rest
orientations), and a gait or swim cycle of a few seconds, so that ground contact, symmetry and limb
lengths mean what they mean on real rigs. Each creature carries the category a person would give it and
why; :data:`CREATURES` lists them by name (one clip each, no random numbers). :data:`RIG_FAMILIES` and
:func:`make_rig` make rigs of many clips (walking to lying down) of proportions drawn from a seed,
deterministic for the seed: the evaluation's tuning and held-out rigs.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import kinematics, quat
from ..data import Clip, Motion, Provenance, Skeleton

X, Y, Z = np.eye(3)


@dataclass
class _Rig:
    """A skeleton under construction: joints with world rest positions and per-joint swing cycles."""

    names: list[str] = field(default_factory=list)
    parents: list[int] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    swings: list[tuple[int, np.ndarray, float, float, float]] = field(default_factory=list)

    def add(self, name: str, parent: int, pos) -> int:
        self.names.append(name)
        self.parents.append(parent)
        self.positions.append(np.asarray(pos, dtype=np.float64))
        return len(self.names) - 1

    def chain(self, name: str, parent: int, points) -> list[int]:
        """Joints ``name0, name1, ...`` at ``points``, each the child of the one before."""
        ids = []
        for k, p in enumerate(points):
            parent = self.add(f"{name}{k}", parent, p)
            ids.append(parent)
        return ids

    def swing(self, joint: int, axis, amplitude: float, phase: float = 0.0, frequency: float = 1.0) -> None:
        """Rotate ``joint`` about ``axis`` by ``amplitude * sin(2 pi f t + phase)`` radians."""
        self.swings.append((joint, np.asarray(axis, dtype=np.float64), amplitude, phase, frequency))

    def clip(
        self, name: str, fps: float = 30.0, seconds: float = 2.0, travel=(0.0, 0.0, 0.0), bob: float = 0.0
    ) -> Clip:
        j = len(self.names)
        t = np.arange(int(round(seconds * fps)))[:, None] / fps  # (T, 1)
        aa = np.zeros((len(t), j, 3))
        for joint, axis, amp, phase, freq in self.swings:
            aa[:, joint] += axis * (amp * np.sin(2 * np.pi * freq * t + phase))
        angle = np.linalg.norm(aa, axis=-1)
        rot = quat.from_axis_angle(np.where(angle[..., None] > 1e-12, aa, X), angle).astype(np.float32)
        off = np.zeros((len(t), j, 3), dtype=np.float32)
        off[:, 0] = np.asarray(travel) * t + np.array([0.0, 1.0, 0.0]) * bob * np.sin(4 * np.pi * t)
        rest_pos = np.stack(self.positions).astype(np.float32)
        skel = Skeleton(np.asarray(self.parents, np.int32), quat.identity((j,)), rest_pos, list(self.names))
        aid = f"creature_{name}"
        sha = hashlib.sha256(name.encode()).hexdigest()
        prov = Provenance(f"generated://creatures/{name}", sha, "generated", "CC0-1.0", fps)
        weights = np.ones(j, dtype=np.float32)
        return Clip(f"{aid}/0000", aid, name, skel, Motion(fps, rot, off), prov, weights, {"creature": name})


def _leg(rig: _Rig, name: str, parent: int, hip, knee, ankle, toes=(), phase: float = 0.0, amp: float = 0.5):
    """A leg: hip, knee, ankle joints, then toe chains (each a list of points) from the ankle."""
    ids = rig.chain(name, parent, [hip, knee, ankle])
    for k, toe in enumerate(toes):
        rig.chain(f"{name}_toe{k}_", ids[-1], toe)
    rig.swing(ids[0], X, amp, phase)
    rig.swing(ids[1], X, amp * 0.6, phase + 1.0)
    return ids


def _humanoid(fingers: bool, t_pose: bool, extras: bool) -> _Rig:
    r = _Rig()
    hips = r.add("Hips", -1, (0, 0.95, 0))
    spine = r.chain("Spine", hips, [(0, 1.1, 0), (0, 1.25, 0), (0, 1.4, 0)])
    head = r.chain("Neck", spine[-1], [(0, 1.55, 0), (0, 1.7, 0), (0, 1.82, 0)])
    for side, s in (("L", 1.0), ("R", -1.0)):
        if t_pose:
            arm_pts = [(s * 0.18, 1.45, 0), (s * 0.45, 1.45, 0), (s * 0.72, 1.45, 0), (s * 0.9, 1.45, 0)]
        else:
            arm_pts = [(s * 0.18, 1.45, 0), (s * 0.3, 1.2, 0), (s * 0.4, 0.98, 0.02), (s * 0.46, 0.82, 0.04)]
        arm = r.chain(f"{side}Arm", spine[-1], arm_pts)
        r.swing(arm[1], X, 0.4, np.pi if s > 0 else 0.0)
        hand = np.asarray(arm_pts[-1])
        if fingers:
            d = (hand - np.asarray(arm_pts[-2])) / np.linalg.norm(hand - np.asarray(arm_pts[-2]))
            for f in range(5):
                base = hand + np.array([0, 0, 0.025 * (f - 2)])
                r.chain(f"{side}Finger{f}_", arm[-1], [base + d * 0.03 * (k + 1) for k in range(3)])
        foot_x = s * 0.12
        toes = [[(foot_x, 0.02, 0.12), (foot_x, 0.01, 0.18)]]
        leg = _leg(
            r,
            f"{side}Leg",
            hips,
            (foot_x, 0.9, 0),
            (foot_x, 0.5, 0.02),
            (foot_x, 0.08, 0),
            toes,
            phase=0.0 if s > 0 else np.pi,
        )
        if extras:  # a robot's armour plates and pistons: short unskinned-looking leaves all over the limbs
            r.add(f"{side}ShoulderPad", arm[0], (s * 0.3, 1.6, 0))
            r.add(f"{side}ElbowPiston", arm[1], (s * 0.5, 1.35, -0.08))
            r.add(f"{side}KneePlate", leg[1], (s * 0.16, 0.52, 0.1))
    if extras:
        r.add("Antenna", head[-1], (0, 2.0, 0))
        r.add("BackVent", spine[1], (0, 1.25, -0.2))
    return r


def human_t_pose() -> Clip:
    return _humanoid(fingers=False, t_pose=True, extras=False).clip("human_t_pose", travel=(0, 0, 1.2))


def human_fingers() -> Clip:
    return _humanoid(fingers=True, t_pose=False, extras=False).clip("human_fingers", travel=(0, 0, 1.2))


def humanoid_robot() -> Clip:
    return _humanoid(fingers=True, t_pose=True, extras=True).clip("humanoid_robot", travel=(0, 0, 0.8))


def _quadruped(legs_len: float, tail_on_ground: bool) -> _Rig:
    r = _Rig()
    h = legs_len + 0.1
    pelvis = r.add("Pelvis", -1, (0, h, -0.3))
    spine = r.chain("Spine", pelvis, [(0, h + 0.02, -0.1), (0, h + 0.03, 0.1), (0, h + 0.03, 0.3)])
    r.chain("Neck", spine[-1], [(0, h + 0.2, 0.42), (0, h + 0.3, 0.5), (0, h + 0.28, 0.62)])
    tail_y = 0.02 if tail_on_ground else h
    r.chain("Tail", pelvis, [(0, h - 0.05, -0.45), (0, (h + tail_y) / 2, -0.6), (0, tail_y, -0.75)])
    for k, (attach, z) in enumerate(((pelvis, -0.3), (spine[-1], 0.3))):
        for side, s in (("L", 1.0), ("R", -1.0)):
            phase = (0.0 if s > 0 else np.pi) + k * np.pi / 2
            toes = [[(s * 0.11, 0.01, z + 0.06)]]
            _leg(
                r,
                f"{'Hind' if k == 0 else 'Front'}{side}",
                attach,
                (s * 0.1, h - 0.05, z),
                (s * 0.11, h * 0.5, z + 0.04),
                (s * 0.11, 0.06, z),
                toes,
                phase,
                0.4,
            )
    return r


def dog() -> Clip:
    return _quadruped(0.45, tail_on_ground=False).clip("dog", travel=(0, 0, 1.0))


def lizard() -> Clip:
    return _quadruped(0.12, tail_on_ground=True).clip("lizard", travel=(0, 0, 0.4))


def _bird(wings_spread: bool) -> _Rig:
    r = _Rig()
    pelvis = r.add("Pelvis", -1, (0, 0.35, 0))
    body = r.chain("Body", pelvis, [(0, 0.38, 0.1), (0, 0.4, 0.18)])
    r.chain("Neck", body[-1], [(0, 0.5, 0.24), (0, 0.6, 0.26), (0, 0.64, 0.32)])
    tail = r.add("Tail", pelvis, (0, 0.36, -0.15))
    for f in range(3):
        r.add(f"TailFeather{f}", tail, (0.05 * (f - 1), 0.36, -0.28))
    for side, s in (("L", 1.0), ("R", -1.0)):
        if wings_spread:
            pts = [(s * 0.06, 0.42, 0.14), (s * 0.3, 0.45, 0.12), (s * 0.55, 0.46, 0.08), (s * 0.75, 0.45, 0.02)]
        else:
            pts = [(s * 0.06, 0.42, 0.14), (s * 0.09, 0.38, 0.02), (s * 0.09, 0.4, -0.08), (s * 0.08, 0.37, -0.2)]
        wing = r.chain(f"Wing{side}", body[-1], pts)
        for f in range(3):
            r.add(f"Wing{side}Feather{f}", wing[-1 - f], np.asarray(pts[-1 - f]) + (0, -0.02, -0.08))
        r.swing(wing[0], Z, (0.8 if wings_spread else 0.1) * s, 0.0, 2.0)
        toes = [[(s * 0.06 + 0.03 * (k - 1), 0.01, 0.05), (s * 0.06 + 0.05 * (k - 1), 0.0, 0.1)] for k in range(3)]
        toes.append([(s * 0.06, 0.01, -0.04), (s * 0.06, 0.0, -0.07)])
        _leg(
            r,
            f"Leg{side}",
            pelvis,
            (s * 0.06, 0.33, 0),
            (s * 0.06, 0.22, -0.05),
            (s * 0.06, 0.04, 0),
            toes,
            0.0 if s > 0 else np.pi,
            0.35,
        )
    return r


def bird_spread() -> Clip:
    return _bird(True).clip("bird_spread")


def bird_folded() -> Clip:
    return _bird(False).clip("bird_folded", travel=(0, 0, 0.3))


def _arthropod(pairs: int, claws: bool, body_h: float) -> _Rig:
    r = _Rig()
    body = r.add("Body", -1, (0, body_h, 0))
    thorax = r.chain("Thorax", body, [(0, body_h, 0.08 * (k + 1)) for k in range(2)])
    r.chain("Antenna", thorax[-1], [(0.02, body_h + 0.06, 0.3), (0.04, body_h + 0.1, 0.38)])
    for k in range(pairs):
        z = 0.16 - 0.32 * k / max(1, pairs - 1)
        for side, s in (("L", 1.0), ("R", -1.0)):
            attach = thorax[-1] if z > 0.08 else (thorax[0] if z > -0.04 else body)
            pts = [(s * 0.05, body_h, z), (s * 0.2, body_h + 0.12, z * 1.4), (s * 0.35, 0.0, z * 1.8)]
            leg = r.chain(f"Leg{k}{side}", attach, pts)
            r.swing(leg[0], Y, 0.3, (k + (0 if s > 0 else 1)) * np.pi)
    if claws:
        for side, s in (("L", 1.0), ("R", -1.0)):
            pts = [(s * 0.06, body_h + 0.02, 0.2), (s * 0.15, body_h + 0.1, 0.32), (s * 0.12, body_h + 0.14, 0.45)]
            claw = r.chain(f"Claw{side}", thorax[-1], pts)
            r.add(f"Claw{side}Pincer", claw[-1], (s * 0.1, body_h + 0.12, 0.52))
            r.swing(claw[1], X, 0.3)
    return r


def insect() -> Clip:
    return _arthropod(3, claws=False, body_h=0.1).clip("insect", travel=(0, 0, 0.3))


def spider() -> Clip:
    return _arthropod(4, claws=False, body_h=0.12).clip("spider", travel=(0, 0, 0.3))


def crab() -> Clip:
    return _arthropod(4, claws=True, body_h=0.1).clip("crab", travel=(0.3, 0, 0))


def octopus() -> Clip:
    r = _Rig()
    mantle = r.add("Mantle", -1, (0, 0.3, 0))
    r.chain("Head", mantle, [(0, 0.45, -0.05), (0, 0.6, -0.1)])
    for k in range(8):
        a = 2 * np.pi * k / 8
        d = np.array([np.cos(a), 0, np.sin(a)])
        pts = [d * 0.08 + (0, 0.2, 0), d * 0.22 + (0, 0.06, 0), d * 0.38 + (0, 0.01, 0), d * 0.55]
        arm = r.chain(f"Arm{k}_", mantle, pts)
        r.swing(arm[1], np.cross(Y, d), 0.25, k)
    return r.clip("octopus", travel=(0, 0, 0.1))


def snake() -> Clip:
    r = _Rig()
    prev = -1
    for k in range(14):
        prev = r.add(f"Spine{k}", prev, (0, 0.03, 0.9 - 0.13 * k))
        r.swing(prev, Y, 0.25, 0.6 * k)
    return r.clip("snake", travel=(0, 0, 0.3))


def _fish(length: float, fins: bool) -> _Rig:
    r = _Rig()
    prev = -1
    spine = []
    for k in range(7):
        prev = r.add(f"Spine{k}", prev, (0, 0.5, length * (0.5 - k / 6)))
        spine.append(prev)
        r.swing(prev, Y, 0.05 + 0.04 * k, -0.8 * k, 1.5)
    for side, s in (("L", 1.0), ("R", -1.0)):
        r.chain(f"Fluke{side}", spine[-1], [(s * 0.12 * length, 0.5, -0.58 * length)])
        if fins:
            r.chain(
                f"Pectoral{side}",
                spine[1],
                [(s * 0.06 * length, 0.47, length * 0.3), (s * 0.14 * length, 0.44, length * 0.26)],
            )
    if fins:
        r.chain("Dorsal", spine[3], [(0, 0.5 + 0.08 * length, 0), (0, 0.5 + 0.12 * length, -0.05 * length)])
    return r


def fish() -> Clip:
    return _fish(0.6, fins=True).clip("fish", travel=(0, 0, 0.5))


def dolphin() -> Clip:
    return _fish(2.0, fins=False).clip("dolphin", travel=(0, 0, 2.0))


def door() -> Clip:
    r = _Rig()
    frame = r.add("Frame", -1, (0, 0, 0))
    hinge = r.add("Hinge", frame, (0.5, 1.0, 0))
    r.add("Handle", hinge, (0.0, 1.0, 0))
    r.swing(hinge, Y, 1.0, 0.0, 0.5)
    return r.clip("door")


def desk_lamp() -> Clip:
    r = _Rig()
    ids = r.chain("Arm", -1, [(0, 0, 0), (0, 0.05, 0), (0.1, 0.3, 0), (0.3, 0.45, 0), (0.4, 0.4, 0)])
    r.add("Bulb", ids[-1], (0.42, 0.34, 0))
    r.add("Switch", ids[0], (0.05, 0.02, 0.05))
    for k in ids[1:4]:
        r.swing(k, Z, 0.3, k)
    return r.clip("desk_lamp")


def tree() -> Clip:
    r = _Rig()
    trunk = r.chain("Trunk", -1, [(0, 0, 0), (0, 1, 0), (0, 2, 0)])
    for k in range(4):
        a = 2 * np.pi * k / 4
        d = np.array([np.cos(a), 0, np.sin(a)])
        b = r.chain(f"Branch{k}_", trunk[-1], [d * 0.6 + (0, 2.4, 0), d * 1.0 + (0, 2.9, 0)])
        r.swing(b[0], np.cross(Y, d), 0.08, k)
    return r.clip("tree")


#: name -> (factory, the category a person gives it, why)
CREATURES: dict[str, tuple[Callable[[], Clip], str, str]] = {
    "human_t_pose": (human_t_pose, "biped", "two legs walking, two arms spread in a T-pose"),
    "human_fingers": (human_fingers, "biped", "A-pose human with five three-joint fingers per hand and toes"),
    "humanoid_robot": (humanoid_robot, "biped", "T-posed humanoid with fingers, armour plates and pistons"),
    "dog": (dog, "quadruped", "four legs in a trot, neck, head and a raised tail"),
    "lizard": (lizard, "quadruped", "four short sprawled legs and a tail dragging on the ground"),
    "bird_spread": (bird_spread, "avian", "two legs with four toes each, flapping spread wings, tail feathers"),
    "bird_folded": (bird_folded, "avian", "two legs with four toes each, wings folded along a horizontal body"),
    "insect": (insect, "hexapod", "six legs in a tripod gait and antennae"),
    "spider": (spider, "octopod", "eight legs and antennae"),
    "crab": (crab, "octopod", "eight walking legs and two raised claws, walking sideways"),
    "octopus": (octopus, "octopod", "eight arms spread on the ground under a mantle"),
    "snake": (snake, "serpentine", "one 14-joint chain undulating on the ground"),
    "fish": (fish, "aquatic", "horizontal spine swimming, tail flukes, pectoral and dorsal fins"),
    "dolphin": (dolphin, "aquatic", "a long horizontal spine with flukes, swimming"),
    "door": (door, "others", "a door on a hinge"),
    "desk_lamp": (desk_lamp, "others", "an articulated lamp arm on a base"),
    "tree": (tree, "others", "a trunk with four swaying branches"),
}


def make_creature(name: str) -> Clip:
    """The generated clip of creature ``name`` (one of :data:`CREATURES`), its label in ``meta['creature']``."""
    try:
        factory = CREATURES[name][0]
    except KeyError:
        raise ValueError(f"unknown creature {name!r}; known: {sorted(CREATURES)}") from None
    return factory()


# -- rigs with several clips: randomised body plans in varied motion ------------------------------------------
#
# A category is a property of a rig, not of one clip, so the evaluation needs rigs with many clips: walking,
# sitting, lying down, falling, crawling on hands and knees. :func:`make_rig` builds one from a family
# (:data:`RIG_FAMILIES`) and a seed: proportions, joint counts, helper bones and units are drawn from the
# seed, motions are keyframed poses blended over time. Everything is deterministic for ``(family, seed)``.


def _q(axis, angle) -> np.ndarray:
    """``(4,)`` rotation by ``angle`` radians about ``axis`` (w, x, y, z)."""
    axis = np.asarray(axis, dtype=np.float64)
    return quat.from_axis_angle(axis / np.linalg.norm(axis), np.asarray(angle, dtype=np.float64))


def _qs(*parts) -> np.ndarray:
    """The rotation ``parts[0]`` then ``parts[1]`` ... as ``(axis, angle)`` pairs composed in the parent frame."""
    out = quat.identity((), np.float64)
    for axis, angle in parts:
        out = quat.mul(_q(axis, angle), out)
    return out


@dataclass
class _Body:
    """A generated rig: the skeleton under construction and the roles of its joints, for keyframed motion."""

    rig: _Rig
    roles: dict[str, list] = field(default_factory=dict)
    hip_height: float = 1.0
    height: float = 1.8
    units: float = 1.0  # metres per unit of the written positions

    def role(self, name: str) -> list:
        return self.roles.setdefault(name, [])


def _pose_clip(body: _Body, name: str, aid: str, index: int, poses, seconds: float, fps: float = 30.0) -> Clip:
    """A clip whose frame at time ``t`` is ``poses(t) -> ({joint: quaternion}, root offset (3,))``."""
    r = body.rig
    j = len(r.names)
    n = int(round(seconds * fps))
    rot = np.tile(quat.identity((j,)), (n, 1, 1))
    off = np.zeros((n, j, 3))
    for k in range(n):
        local, root_off = poses(k / fps)
        for joint, qv in local.items():
            rot[k, joint] = qv
        off[k, 0] = np.asarray(root_off) / body.units
    rest = (np.stack(r.positions) / body.units).astype(np.float32)
    skel = Skeleton(np.asarray(r.parents, np.int32), quat.identity((j,)), rest, list(r.names))
    if body.roles.get("ik"):  # IK targets follow the joints they drive, as an animator keys them
        m_g, p_g = kinematics.forward(skel.parents, skel.rest_rotations, rest, rot, off)
        for ik, target in body.roles["ik"]:
            f = int(skel.parents[ik])
            local = quat.rotate(quat.conj(m_g[:, f]), p_g[:, target] - p_g[:, f])
            off[:, ik] = local - (rest[ik] - rest[f])
    sha = hashlib.sha256(aid.encode()).hexdigest()
    prov = Provenance(f"generated://rigs/{aid}", sha, "generated", "CC0-1.0", fps)
    return Clip(
        f"{aid}/{index:04d}",
        aid,
        name,
        skel,
        Motion(fps, rot.astype(np.float32), off.astype(np.float32)),
        prov,
        np.ones(j, dtype=np.float32),
        {"creature": aid},
    )


def _ramp(t: float, start: float, length: float) -> float:
    """0 before ``start``, 1 after ``start + length``, smooth in between."""
    x = min(max((t - start) / max(length, 1e-9), 0.0), 1.0)
    return x * x * (3 - 2 * x)


def _biped_body(rng: np.random.Generator, kind: str) -> _Body:
    """A humanoid of random proportions; ``kind`` adds what its family has (helper bones, tail, arms, units)."""
    s = rng.uniform(0.8, 1.15) * (rng.uniform(0.4, 0.8) if kind == "crouching" else 1.0)
    leg = s * rng.uniform(0.82, 1.0)
    hip_w = s * rng.uniform(0.08, 0.13)
    r = _Rig()
    b = _Body(r, hip_height=leg + 0.05 * s)
    h = b.hip_height
    hips = r.add("Hips", -1, (0, h, 0))
    mocap = kind == "mocap"
    n_spine = int(rng.integers(2, 4)) if mocap else 3
    torso = s * rng.uniform(0.5, 0.62)
    spine = r.chain("Spine", hips, [(0, h + torso * (k + 1) / n_spine, 0) for k in range(n_spine)])
    top = h + torso
    neck = r.chain("Neck", spine[-1], [(0, top + 0.1 * s, 0.01), (0, top + 0.22 * s, 0.02)])
    if mocap and rng.random() < 0.5:
        r.add("HeadEnd", neck[-1], (0, top + 0.32 * s, 0.02))
    b.height = top + 0.3 * s
    pairs = int(rng.integers(2, 4)) if kind == "multi_armed" else 1
    helpers = kind == "robot"
    fingers = helpers or (mocap and rng.random() < 0.5)
    # a skeleton is symmetric: what a side has is drawn once for both
    n_fingers, n_knuckles = (2, 1) if helpers else (int(rng.integers(1, 3)), 3)
    toe_end = mocap and rng.random() < 0.6
    for side, sg in (("L", 1.0), ("R", -1.0)):
        for p in range(pairs):
            y0 = top - 0.05 * s - p * 0.18 * s
            collar = r.add(f"{side}Collar{p}", spine[-1], (sg * 0.05 * s, y0, 0)) if mocap else spine[-1]
            upper, fore = s * rng.uniform(0.27, 0.33), s * rng.uniform(0.24, 0.29)
            arm = r.chain(
                f"{side}Arm{p}_",
                collar,
                [(sg * 0.18 * s, y0, 0), (sg * (0.18 * s + upper), y0, 0), (sg * (0.18 * s + upper + fore), y0, 0)],
            )
            b.role(f"arm{p}").append((arm, sg))
            hand = np.asarray(r.positions[arm[-1]])
            if fingers:
                # a robot's two gripper fingers of one joint; a mocap hand's one or two of three
                for f in range(n_fingers):
                    base = hand + np.array([sg * 0.02 * s, 0, 0.02 * s * (f - 2)])
                    r.chain(
                        f"{side}Finger{p}{f}_", arm[-1], [base + (sg * 0.03 * s * k, 0, 0) for k in range(n_knuckles)]
                    )
            elif mocap:
                r.add(f"{side}HandEnd{p}", arm[-1], hand + (sg * 0.08 * s, 0, 0))
            if helpers:
                r.add(f"{side}UpperTwist{p}", arm[0], (sg * (0.18 * s + upper / 2), y0, 0))
                r.add(f"{side}ForeTwist{p}", arm[1], (sg * (0.18 * s + upper + fore / 2), y0, 0))
                r.add(f"{side}ShoulderPad{p}", arm[0], (sg * 0.25 * s, y0 + 0.1 * s, 0))
        x = sg * hip_w
        root_joint = r.add(f"{side}HipJoint", hips, (x * 0.5, h - 0.02 * s, 0)) if mocap else hips
        knee_y = h * rng.uniform(0.5, 0.56)
        ankle_y = 0.07 * s
        legj = r.chain(f"{side}Leg", root_joint, [(x, h - 0.05 * s, 0), (x, knee_y, 0.02 * s), (x, ankle_y, 0)])
        toe = r.add(f"{side}Toe", legj[-1], (x, 0.02 * s, 0.12 * s))
        if toe_end:
            r.add(f"{side}ToeEnd", toe, (x, 0.01 * s, 0.18 * s))
        b.role("legs").append((legj, sg))
        if helpers:
            r.add(f"{side}ThighTwist", legj[0], (x, (h + knee_y) / 2, 0))
            r.add(f"{side}KneePlate", legj[1], (x, knee_y + 0.02 * s, 0.1 * s))
            b.role("ik").append((r.add(f"{side}FootIK", hips, (x, ankle_y, 0)), legj[-1]))  # where the foot is
    if helpers:
        r.add("Antenna", neck[-1], (0, top + 0.4 * s, -0.03 * s))
        r.add("ChestPlate", spine[-2], (0, top - 0.1 * s, 0.14 * s))
        r.add("BackVent", spine[0], (0, h + 0.15 * s, -0.16 * s))
        for arm, sg in b.roles["arm0"]:
            b.role("ik").append((r.add(f"HandIK{sg:+.0f}", hips, r.positions[arm[-1]]), arm[-1]))
        arm_r = b.roles["arm0"][1][0]
        hand_r = np.asarray(r.positions[arm_r[-1]])
        r.chain("Prop", arm_r[-1], [hand_r + (0, 0, 0.15 * s), hand_r + (0, 0, 0.7 * s)])
    if kind == "tailed":
        n_tail = int(rng.integers(4, 8))
        tail_len = s * rng.uniform(0.6, 1.1)
        pts = [(0, h * (1 - (k + 1) / n_tail) + 0.02 * s, -tail_len * (k + 1) / n_tail) for k in range(n_tail)]
        b.role("tail").extend(r.chain("Tail", hips, pts))
    b.roles["hips"] = [hips]
    b.roles["spine"] = spine
    b.units = {"mocap": float(rng.choice([0.01, 0.0254, 1.0]))}.get(kind, 1.0)
    return b


def _biped_motions(b: _Body, rng: np.random.Generator, crouch: float = 0.0) -> list:
    """``(name, poses(t), seconds)`` for a humanoid: a repertoire from walking to lying down."""
    legs, arms = b.roles["legs"], [a for k, v in b.roles.items() if k.startswith("arm") for a in v]
    spine, h = b.roles["spine"], b.hip_height
    speed = rng.uniform(0.8, 1.3)

    def base(t, bend=crouch):
        """A standing pose (knees bent by ``bend`` radians) with arms down from the T-pose."""
        out = {}
        for legj, _ in legs:
            out[legj[0]] = _q(X, -bend)
            out[legj[1]] = _q(X, 2 * bend)
            out[legj[2]] = _q(X, -bend)
        for arm, sg in arms:
            out[arm[0]] = _q(Z, -sg * 1.2)
        drop = h * (1 - np.cos(bend))
        return out, np.array([0.0, -drop, 0.0])

    def gait(t, amp, travel, bob=0.0):
        out, off = base(t)
        for legj, sg in legs:
            ph = 2 * np.pi * speed * t + (0 if sg > 0 else np.pi)
            out[legj[0]] = _q(X, -crouch + amp * np.sin(ph))
            out[legj[1]] = _q(X, 2 * crouch + amp * 0.8 * max(0.0, np.sin(ph + 1.2)))
        for arm, sg in arms:
            ph = 2 * np.pi * speed * t + (np.pi if sg > 0 else 0)
            out[arm[0]] = _qs((Z, -sg * 1.2), (X, 0.5 * amp * np.sin(ph)))
        off = off + np.array([0, bob * abs(np.sin(2 * np.pi * speed * t)), travel * t])
        return out, off

    def sit(t):
        k = _ramp(t, 0.3, 1.0)
        out, _ = base(t, 0.0)
        for legj, _ in legs:
            out[legj[0]] = _q(X, -np.pi / 2 * k)
            out[legj[1]] = _q(X, np.pi / 2 * k)
        thigh = h - 0.5 * h
        return out, np.array([0, -thigh * k, 0.0])

    def lie(t, start=0.4, length=1.2, sign=-1.0):
        k = _ramp(t, start, length)
        out, off = base(t, crouch * (1 - k))
        out[b.roles["hips"][0]] = _q(X, sign * np.pi / 2 * k)
        return out, off * (1 - k) + np.array([0, -(h - 0.08 * b.height) * k, 0.0])

    def crawl(t):
        k = _ramp(t, 0.2, 0.8)
        out = {b.roles["hips"][0]: _q(X, 1.35 * k)}
        swing = 0.25 * np.sin(2 * np.pi * speed * t) * k
        for legj, sg in legs:
            out[legj[0]] = _q(X, -1.35 * k + sg * swing)
            out[legj[1]] = _q(X, 1.5 * k)
        for arm, sg in arms:
            out[arm[0]] = _qs((Z, -sg * 1.2 * (1 - k)), (X, -1.35 * k - sg * swing))
        return out, np.array([0, -(h - 0.5 * h) * k, 0.3 * t * k])

    def jump(t):
        ph = (t * 1.2) % 1.0
        crouch_k = np.sin(np.pi * ph / 0.3) if ph < 0.3 else 0.0
        air = np.sin(np.pi * (ph - 0.3) / 0.7) if ph >= 0.3 else 0.0
        out, off = base(t, crouch + 0.6 * crouch_k)
        for arm, sg in arms:
            out[arm[0]] = _q(Z, -sg * (1.2 - 1.8 * air))
        return out, off + np.array([0, 0.5 * air, 0.0])

    def dance(t):
        out, off = base(t)
        for arm, sg in arms:
            out[arm[0]] = _qs((Z, -sg * (1.2 - 1.6 * abs(np.sin(np.pi * t)))), (Y, 0.5 * np.sin(3 * t)))
            out[arm[1]] = _q(Y, sg * 0.8 * np.sin(4 * t))
        out[spine[0]] = _q(Y, 0.4 * np.sin(2 * t))
        out[b.roles["hips"][0]] = _q(Z, 0.12 * np.sin(4 * t))
        return out, off + np.array([0.1 * np.sin(2 * t), 0.04 * abs(np.sin(4 * t)), 0.0])

    def punch(t):
        out, off = base(t)
        arm, sg = arms[int(t * 2) % len(arms)]
        out[arm[0]] = _qs((Z, -sg * 0.2), (Y, -sg * 1.3 * abs(np.sin(2 * np.pi * t))))
        return out, off

    def kick(t):
        out, off = base(t)
        legj, _ = legs[0]
        out[legj[0]] = _q(X, -1.4 * abs(np.sin(np.pi * t)))
        return out, off

    def idle(t):
        out, off = base(t)
        out[spine[0]] = _q(X, 0.04 * np.sin(2 * t))
        for arm, sg in arms:
            out[arm[1]] = _q(Z, sg * 0.1 * np.sin(1.5 * t))
        return out, off

    def wave(t):
        out, off = idle(t)
        arm, sg = arms[0]
        out[arm[0]] = _q(Z, sg * 1.1)
        out[arm[1]] = _q(Z, sg * 0.5 * np.sin(6 * t))
        return out, off

    return [
        ("idle", idle, 2.0),
        ("walk", lambda t: gait(t, 0.45, 1.2 * speed), 2.0),
        ("run", lambda t: gait(t, 0.8, 3.0 * speed, 0.05 * h), 1.5),
        ("jump", jump, 2.0),
        ("sit_down", sit, 2.5),
        ("lie_down", lie, 3.0),
        ("death_fall", lambda t: lie(t, 0.2, 0.6, -1.0), 2.5),
        ("fall_forward", lambda t: lie(t, 0.2, 0.7, 1.0), 2.5),
        ("crawl", crawl, 3.0),
        ("dance", dance, 3.0),
        ("punch", punch, 2.0),
        ("kick", kick, 2.0),
        ("wave", wave, 2.0),
    ]


def _tailed_biped_motions(b, rng):
    motions = _biped_motions(b, rng)
    tail = b.roles.get("tail", [])

    def with_tail(poses):
        def f(t):
            out, off = poses(t)
            for k, joint in enumerate(tail):
                out[joint] = _q(Y, 0.15 * np.sin(3 * t + 0.5 * k))
            return out, off

        return f

    return [(n, with_tail(p), s) for n, p, s in motions]


def _legged_body(rng: np.random.Generator, pairs: int, kind: str) -> _Body:
    """A body carried on ``pairs`` pairs of legs: quadrupeds (long-necked or not) and six-legged robots."""
    r = _Rig()
    long_neck = kind == "long_neck"
    leg = rng.uniform(0.3, 1.6) if pairs == 2 else rng.uniform(0.1, 0.5)
    body_len = leg * rng.uniform(0.9, 1.6) if pairs == 2 else leg * rng.uniform(1.5, 3.0)
    h = leg + 0.08 * leg
    b = _Body(r, hip_height=h)
    n_spine = int(rng.integers(2, 6))
    pelvis = r.add("Pelvis", -1, (0, h, -body_len / 2))
    spine = r.chain("Spine", pelvis, [(0, h, -body_len / 2 + body_len * (k + 1) / n_spine) for k in range(n_spine)])
    n_neck = int(rng.integers(5, 9)) if long_neck else int(rng.integers(1, 4))
    neck_len = body_len * (rng.uniform(1.2, 2.2) if long_neck else rng.uniform(0.2, 0.5))
    rise = 0.85 if long_neck else 0.5
    neck = r.chain(
        "Neck",
        spine[-1],
        [
            (0, h + neck_len * rise * (k + 1) / n_neck, body_len / 2 + neck_len * 0.5 * (k + 1) / n_neck)
            for k in range(n_neck)
        ],
    )
    r.add("Head", neck[-1], np.asarray(r.positions[neck[-1]]) + (0, 0.02, 0.15 * leg))
    if pairs == 2 or rng.random() < 0.5:
        n_tail = int(rng.integers(1, 6))
        r.chain("Tail", pelvis, [(0, h - 0.05 * leg * k, -body_len / 2 - 0.2 * leg * (k + 1)) for k in range(n_tail)])
    if kind == "robot":
        for k in range(int(rng.integers(2, 6))):  # sensors and antennae on the hull
            r.add(f"Sensor{k}", spine[k % len(spine)], (0.05 * (k - 2) * leg, h + 0.1 * leg, 0.0))
    attach = [pelvis] + spine
    foot_joint = rng.random() < 0.6
    legs = []
    for p in range(pairs):
        z = -body_len / 2 + body_len * p / max(pairs - 1, 1)
        host = attach[int(round(p / max(pairs - 1, 1) * (len(attach) - 1)))]
        for side, sg in (("L", 1.0), ("R", -1.0)):
            w = 0.12 * leg if pairs == 2 else 0.5 * leg
            if pairs == 2:
                pts = [(sg * w, h - 0.05 * leg, z), (sg * w, h * 0.5, z + 0.05 * leg), (sg * w, 0.06 * leg, z)]
            else:
                pts = [(sg * w * 0.4, h, z), (sg * w, h + 0.3 * leg, z), (sg * w * 1.6, 0.05 * leg, z)]
            legj = r.chain(f"Leg{p}{side}_", host, pts)
            if foot_joint:
                r.add(f"Leg{p}{side}_foot", legj[-1], np.asarray(pts[-1]) * (1, 0, 1) + (0, 0.01 * leg, 0.06 * leg))
            legs.append((legj, sg, p))
    b.roles["legs"] = legs
    b.roles["neck"] = neck
    b.height = h + neck_len * rise
    return b


def _legged_motions(b: _Body, rng: np.random.Generator) -> list:
    legs, neck = b.roles["legs"], b.roles["neck"]
    speed = rng.uniform(0.8, 1.6)

    def gait(t, amp, travel):
        out = {}
        for legj, sg, p in legs:
            ph = 2 * np.pi * speed * t + (0 if sg > 0 else np.pi) + p * np.pi / 2
            out[legj[0]] = _q(X, amp * np.sin(ph))
            out[legj[1]] = _q(X, amp * 0.6 * max(0.0, np.sin(ph + 1.0)))
        return out, np.array([0, 0, travel * t])

    def graze(t):
        out, off = gait(0.0, 0.0, 0.0)
        out[neck[0]] = _q(X, 0.9 * _ramp(t, 0.3, 1.0))
        return out, off

    def look(t):
        out, off = gait(0.0, 0.0, 0.0)
        for k, joint in enumerate(neck):
            out[joint] = _q(Y, 0.3 * np.sin(2 * t + 0.3 * k))
        return out, off

    return [
        ("walk", lambda t: gait(t, 0.35, 0.8 * speed), 2.0),
        ("run", lambda t: gait(t, 0.7, 2.5 * speed), 1.5),
        ("idle", look, 2.0),
        ("graze", graze, 2.0),
    ]


def _bird_body(rng: np.random.Generator) -> _Body:
    """A bird standing upright (owl, penguin, heron): a near-vertical body on short legs, wings folded."""
    r = _Rig()
    s = rng.uniform(0.2, 1.2)
    leg = s * rng.uniform(0.12, 0.3)
    h = leg + 0.03 * s
    b = _Body(r, hip_height=h)
    pelvis = r.add("Pelvis", -1, (0, h, 0))
    lean = rng.uniform(0.0, 0.25)
    body = r.chain("Body", pelvis, [(0, h + s * 0.25 * (k + 1), s * lean * 0.25 * (k + 1)) for k in range(2)])
    top = np.asarray(r.positions[body[-1]])
    r.chain("Neck", body[-1], [top + (0, 0.1 * s, 0.02 * s), top + (0, 0.18 * s, 0.06 * s)])
    tail = r.add("Tail", pelvis, (0, h - 0.05 * s, -0.12 * s))
    for f in range(int(rng.integers(1, 4))):
        r.add(f"TailFeather{f}", tail, (0.03 * s * (f - 1), h - 0.08 * s, -0.2 * s))
    wing_len = float(top[1] - h) * rng.uniform(0.75, 1.0)  # folded along the body, the tips over the tail
    wings = []
    feathers = int(rng.integers(0, 4))
    for side, sg in (("L", 1.0), ("R", -1.0)):
        shoulder = top + (sg * 0.06 * s, -0.02 * s, 0)
        pts = [
            shoulder,
            shoulder + (sg * 0.03 * s, -wing_len * 0.45, -0.03 * s),
            shoulder + (sg * 0.03 * s, -wing_len, -0.08 * s),
        ]
        wing = r.chain(f"Wing{side}", body[-1], pts)
        for f in range(feathers):
            r.add(f"Wing{side}Feather{f}", wing[-1], np.asarray(pts[-1]) + (0, -0.03 * s, -0.03 * s * f))
        wings.append((wing, sg))
        toes = [[(sg * 0.05 * s + 0.03 * s * (k - 1), 0.005 * s, 0.06 * s)] for k in range(3)]
        legj = _leg(
            r,
            f"Leg{side}",
            pelvis,
            (sg * 0.05 * s, h - 0.01 * s, 0),
            (sg * 0.05 * s, h * 0.55, 0.02 * s),
            (sg * 0.05 * s, 0.02 * s, 0),
            toes,
            0.0,
            0.0,
        )
        b.role("legs").append((legj, sg))
    r.swings.clear()
    b.roles["wings"] = wings
    b.height = float(top[1] + 0.18 * s)
    return b


def _bird_motions(b: _Body, rng: np.random.Generator) -> list:
    legs, wings = b.roles["legs"], b.roles["wings"]

    def waddle(t):
        out = {}
        for legj, sg in legs:
            ph = 4 * np.pi * t + (0 if sg > 0 else np.pi)
            out[legj[0]] = _q(X, 0.35 * np.sin(ph))
        return out, np.array([0.02 * np.sin(4 * np.pi * t), 0, 0.2 * t])

    def flap(t):
        out = {}
        for wing, sg in wings:
            out[wing[0]] = _q(Z, sg * (1.2 + 0.6 * np.sin(6 * np.pi * t)))
        return out, np.zeros(3)

    def preen(t):
        out = {wings[0][0][0]: _q(Z, 0.3 * np.sin(2 * t))}
        return out, np.zeros(3)

    return [("waddle", waddle, 2.0), ("flap", flap, 2.0), ("preen", preen, 2.0)]


def _family_biped(kind):
    def build(rng):
        b = _biped_body(rng, kind)
        motions = _tailed_biped_motions(b, rng) if kind == "tailed" else _biped_motions(b, rng)
        if kind == "crouching":  # the whole repertoire with knees bent
            motions = _biped_motions(b, rng, crouch=float(rng.uniform(0.4, 0.7)))
        return b, motions

    return build


def _family_legged(pairs, kind):
    def build(rng):
        b = _legged_body(rng, pairs, kind)
        return b, _legged_motions(b, rng)

    return build


def _family_bird(rng):
    b = _bird_body(rng)
    return b, _bird_motions(b, rng)


#: family -> (builder(rng) -> (body, motions), the category a person gives it, why)
RIG_FAMILIES: dict[str, tuple[Callable, str, str]] = {
    "humanoid_robot": (
        _family_biped("robot"),
        "biped",
        "humanoid robot with fingers, twist bones, armour plates, IK targets and a prop; 13 clips from walking "
        "to lying down, sitting and crawling",
    ),
    "mocap_human": (
        _family_biped("mocap"),
        "biped",
        "mocap-like human skeleton (collars, hip joints, end sites) in cm, inches or m, 13 varied clips",
    ),
    "crouching_biped": (_family_biped("crouching"), "biped", "a humanoid that moves with its knees bent"),
    "tailed_humanoid": (_family_biped("tailed"), "biped", "a humanoid with a tail reaching the ground behind it"),
    "multi_armed": (_family_biped("multi_armed"), "biped", "a humanoid with two or three pairs of arms"),
    "long_neck_quadruped": (_family_legged(2, "long_neck"), "quadruped", "four legs and a long rising neck"),
    "quadruped": (_family_legged(2, "plain"), "quadruped", "four legs of random length under a horizontal body"),
    "hexapod_robot": (_family_legged(3, "robot"), "hexapod", "a six-legged robot with sensors on its hull"),
    "upright_bird": (_family_bird, "avian", "a bird standing upright on short legs, wings folded at its sides"),
}


def make_rig(family: str, seed: int) -> list[Clip]:
    """The clips of one generated rig of ``family`` (:data:`RIG_FAMILIES`), drawn from ``seed``; one asset."""
    try:
        build = RIG_FAMILIES[family][0]
    except KeyError:
        raise ValueError(f"unknown rig family {family!r}; known: {sorted(RIG_FAMILIES)}") from None
    rng = np.random.default_rng([seed, *family.encode()])
    body, motions = build(rng)
    aid = f"rig_{family}_{seed:05d}"
    return [_pose_clip(body, name, aid, k, poses, seconds) for k, (name, poses, seconds) in enumerate(motions)]
