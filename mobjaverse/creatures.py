"""Generated creatures with a body plan: labelled rigs of every category, for evaluating category inference.

:mod:`mobjaverse.synthetic` makes random trees with random bone directions (topology fixtures). The rigs here
are built like an artist's: named joints at plausible places (metres, Y up, facing +Z, identity rest
orientations), and a gait or swim cycle of a few seconds, so that ground contact, symmetry and limb
lengths mean what they mean on real rigs. Each creature carries the category a person would give it and
why; :data:`CREATURES` lists them by name. Everything is deterministic (no random numbers).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .data import Clip, Motion, Provenance, Skeleton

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
