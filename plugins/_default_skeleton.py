"""The built-in default skeleton and its named preset poses, for keyframe sketches.

The skeleton is a plausible adult with CMU-subject proportions (humerus 0.28 m, pelvis 1.0 m
above the floor, top of the head 1.65 m), in metres, y-up, facing +z, its left side towards +x.
It has exactly the 24 canonical joints (`plugins.api.CANONICAL_JOINTS`), connected as
`plugins.api.CANONICAL_PARENTS` says; `OFFSETS` gives each joint's rest offset from its parent.

The rest pose (every rotation zero) is a T-pose: legs straight down, arms straight out to the
sides. A pose gives each joint a *local* rotation, which turns the bones leaving that joint
(the ``lknee`` rotation turns the shin, ``root`` the whole body), relative to the parent's
frame, as Euler angles in degrees about the joint's own x, y, z axes, intrinsic, in that order
(``scipy.spatial.transform.Rotation.from_euler("XYZ", angles, degrees=True)``). In the rest
pose every joint frame is the world frame, so the signs read (for the left side; the right
side mirrors ``y`` and ``z``):

============  ====================================================================
joint         rotation
============  ====================================================================
root          x > 0 pitches the whole body forward; y turns it to its left
belly, chest  x > 0 bends the spine forward; z > 0 leans it to the body's right
lhip          x < 0 flexes (thigh forward); z > 0 abducts (thigh out to +x)
lknee         x > 0 flexes (shin backward)
lankle        x > 0 points the toes down; x < 0 lifts them
lshoulder     z < 0 lowers the arm (-90: along the body); z > 0 raises it
              (+90: over the head); y = -90 points it forward
lelbow        y < 0 flexes (forearm forward when the arm hangs down)
============  ====================================================================

Feet: the ankle centre is `ANKLE_HEIGHT` and the ball of the foot (``ltoes``/``rtoes``)
`TOES_HEIGHT` above the floor in the rest pose; a sketch keeps the lowest of these contact
points on the floor (see `plugins.sketch`). Leaf joints (`LEAF_JOINTS`) have no bone to turn.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from .api import CANONICAL_JOINTS, CANONICAL_PARENTS, MIRROR_JOINTS

__all__ = [
    "ANKLE_HEIGHT",
    "EULER_ORDER",
    "LEAF_JOINTS",
    "OFFSETS",
    "PRESETS",
    "TOES_HEIGHT",
    "Preset",
    "mirror_angles",
]

#: Euler convention of every angle triple: intrinsic x, then y, then z, in degrees.
EULER_ORDER = "XYZ"

#: Height of the ankle centre above the floor with the foot flat, metres.
ANKLE_HEIGHT = 0.08
#: Height of the ball of the foot (the ``toes`` joint) above the floor, metres.
TOES_HEIGHT = 0.02

Vec3 = tuple[float, float, float]

_RIGHT = {
    "hip": (0.085, -0.095, 0.03),  # CMU hip joints sit a little forward of the root
    "knee": (0.0, -0.41, 0.0),
    "ankle": (0.0, -0.42, 0.0),
    "toes": (0.0, TOES_HEIGHT - ANKLE_HEIGHT, 0.13),
    "clavicle": (0.0, 0.117, 0.0),  # both clavicles start at the end of CMU 'thorax'
    "shoulder": (0.18, 0.05, 0.0),
    "elbow": (0.28, 0.0, 0.0),  # the humerus: hl = 0.28 m
    "wrist": (0.20, 0.0, 0.0),
    "fingers": (0.14, 0.0, 0.0),  # CMU 'lwrist' + 'lhand'
}

#: Rest offset (metres, y-up, facing +z) of each canonical joint from its canonical parent.
OFFSETS: Mapping[str, Vec3] = MappingProxyType(
    {
        "root": (0.0, 0.0, 0.0),
        "belly": (0.0, 0.115, 0.0),
        "chest": (0.0, 0.115, 0.0),
        "neck": (0.0, 0.117 + 0.099, 0.0),  # CMU 'thorax' + 'lowerneck'
        "head": (0.0, 0.10, 0.0),
        "headtop": (0.0, 0.10, 0.0),
    }
    | {"l" + part: xyz for part, xyz in _RIGHT.items()}
    | {"r" + part: (-xyz[0], xyz[1], xyz[2]) for part, xyz in _RIGHT.items()}
)

#: Joints no other joint hangs from: their rotation would move nothing.
LEAF_JOINTS: frozenset[str] = frozenset(CANONICAL_JOINTS) - {
    p for p in CANONICAL_PARENTS.values() if p is not None
}


@dataclass(frozen=True)
class Preset:
    """A named pose: local Euler angles per joint (others stay at rest) and a default lift.

    Parameters
    ----------
    angles : mapping of str to (float, float, float), degrees
        Joint-local Euler angles (`EULER_ORDER`); joints not listed keep the rest rotation.
    description : str
        What the pose looks like.
    lift : float, metres
        Height of the lowest foot contact point above the floor (airborne poses).
    """

    angles: Mapping[str, Vec3]
    description: str
    lift: float = 0.0


def mirror_angles(angles: Mapping[str, Vec3]) -> dict[str, Vec3]:
    """The left-right mirror image of a pose: sides swapped, y and z angles negated.

    Mirroring in the sagittal plane (x -> -x) keeps a rotation about x and reverses those about
    y and z, and it does so factor by factor, so an intrinsic XYZ triple mirrors term-wise.

    Parameters
    ----------
    angles : mapping of str to (float, float, float), degrees

    Returns
    -------
    dict of str to (float, float, float), degrees
    """
    return {MIRROR_JOINTS.get(j, j): (a[0], -a[1], -a[2]) for j, a in angles.items()}


def _sym(**left: Vec3) -> dict[str, Vec3]:
    """A symmetric pose from its left (and central) joints' angles."""
    out = dict(left)
    out.update({j: a for j, a in mirror_angles(left).items() if j in MIRROR_JOINTS})
    return out


_ARMS_DOWN = _sym(lshoulder=(0.0, 0.0, -85.0), lelbow=(0.0, -10.0, 0.0))
_STANDING = dict(_ARMS_DOWN)

# Left-sided asymmetric poses; the right-sided ones are their mirror images.
_KNEE_RAISE_LEFT = _STANDING | {"lhip": (-90.0, 0.0, 0.0), "lknee": (90.0, 0.0, 0.0)}
_LUNGE_LEFT = _STANDING | {
    "root": (10.0, 0.0, 0.0),
    "lhip": (-85.0, 0.0, 0.0),
    "lknee": (85.0, 0.0, 0.0),
    "lankle": (-10.0, 0.0, 0.0),
    "rhip": (15.0, 0.0, 0.0),
    "rknee": (55.0, 0.0, 0.0),  # tuned so the back foot's ball touches the floor too
    "rankle": (-35.0, 0.0, 0.0),
}
_PUNCH_LEFT = {
    "chest": (0.0, -15.0, 0.0),
    "lshoulder": (0.0, -75.0, 0.0),  # forward, less the chest's twist towards the right
    "rshoulder": (0.0, 0.0, 70.0),
    "relbow": (0.0, 130.0, 0.0),  # the other fist guards the chin
}
_KICK_LEFT = _STANDING | {
    "root": (-10.0, 0.0, 0.0),
    "lhip": (-75.0, 0.0, 0.0),
    "lknee": (5.0, 0.0, 0.0),
    "lankle": (20.0, 0.0, 0.0),
    "rankle": (10.0, 0.0, 0.0),  # the standing foot stays flat under the backward lean
    "lshoulder": (0.0, 0.0, -45.0),
    "rshoulder": (0.0, 0.0, 45.0),
}

_PRESET_LIST: dict[str, Preset] = {
    "t_pose": Preset({}, "rest pose: legs straight, arms straight out to the sides"),
    "standing": Preset(_STANDING, "upright, arms hanging at the sides"),
    "arms_up": Preset(
        _sym(lshoulder=(0.0, 0.0, 80.0)), "standing, both arms straight up over the head"
    ),
    "arms_sideways": Preset(
        _sym(lshoulder=(0.0, 0.0, 0.0)), "standing, arms straight out to the sides, horizontal"
    ),
    "arms_forward": Preset(
        _sym(lshoulder=(0.0, -90.0, 0.0)), "standing, arms straight forward, horizontal"
    ),
    "jack_open": Preset(
        _sym(lshoulder=(0.0, 0.0, 70.0), lhip=(0.0, 0.0, 15.0), lankle=(0.0, 0.0, -15.0)),
        "jumping-jack top: arms up over the head, feet apart",
    ),
    "squat": Preset(
        # trunk forward 35 deg; thighs 80 deg forward of vertical, shins 30 deg, feet flat
        _sym(
            root=(35.0, 0.0, 0.0),
            lhip=(-115.0, 0.0, 0.0),
            lknee=(110.0, 0.0, 0.0),
            lankle=(-30.0, 0.0, 0.0),
            lshoulder=(0.0, -90.0, 0.0),
        ),
        "deep squat, thighs near horizontal, trunk leaning forward, arms forward",
    ),
    "crouch": Preset(
        _sym(
            root=(25.0, 0.0, 0.0),
            lhip=(-90.0, 0.0, 0.0),
            lknee=(90.0, 0.0, 0.0),
            lankle=(-25.0, 0.0, 0.0),
            lshoulder=(0.0, -60.0, -40.0),
            lelbow=(0.0, -30.0, 0.0),
        ),
        "half squat, knees bent about 90 deg, arms forward-down",
    ),
    "jump_prep": Preset(
        _sym(
            root=(25.0, 0.0, 0.0),
            lhip=(-70.0, 0.0, 0.0),
            lknee=(75.0, 0.0, 0.0),
            lankle=(-30.0, 0.0, 0.0),
            lshoulder=(20.0, 0.0, -85.0),
        ),
        "crouched before a jump, knees bent, arms swung back",
    ),
    "jump_air": Preset(
        _sym(
            root=(5.0, 0.0, 0.0),
            lhip=(-20.0, 0.0, 0.0),
            lknee=(25.0, 0.0, 0.0),
            lankle=(25.0, 0.0, 0.0),
            lshoulder=(0.0, -60.0, 50.0),
        ),
        "in the air: knees slightly bent, toes pointing down, arms swung up and forward",
        lift=0.25,
    ),
    "knee_raise_left": Preset(_KNEE_RAISE_LEFT, "standing on the right leg, left thigh raised"),
    "knee_raise_right": Preset(
        mirror_angles(_KNEE_RAISE_LEFT), "standing on the left leg, right thigh raised"
    ),
    "lunge_left": Preset(_LUNGE_LEFT, "forward lunge, left foot in front, right knee low"),
    "lunge_right": Preset(
        mirror_angles(_LUNGE_LEFT), "forward lunge, right foot in front, left knee low"
    ),
    "punch_left": Preset(
        _STANDING | _PUNCH_LEFT, "left arm punched straight forward, right fist at the chin"
    ),
    "punch_right": Preset(
        _STANDING | mirror_angles(_PUNCH_LEFT),
        "right arm punched straight forward, left fist at the chin",
    ),
    "kick_left": Preset(_KICK_LEFT, "front kick: left leg straight forward, arms out"),
    "kick_right": Preset(
        mirror_angles(_KICK_LEFT), "front kick: right leg straight forward, arms out"
    ),
}
_PRESET_LIST["lunge"] = Preset(
    _PRESET_LIST["lunge_right"].angles, "forward lunge, right foot in front (lunge_right)"
)

#: The preset poses by name.
PRESETS: Mapping[str, Preset] = MappingProxyType(dict(sorted(_PRESET_LIST.items())))
