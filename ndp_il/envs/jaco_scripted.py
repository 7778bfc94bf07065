"""Scripted controllers of the Jaco tasks: state -> action, the warm-start teachers.

Notation as in :mod:`ndp_il.envs.jaco`. Their measured success rates are in docs/robots.md.

Scripted controllers. :func:`scripted_pick_action` (above the cube, open, descend, close,
lift) and :func:`scripted_throw_action` (grasp, wind up, swing, release towards the bin) map
the current state of an env to an action; they use damped least-squares inverse kinematics of
the pinch site (:meth:`JacoEnv.solve_ik`) and keep their per-episode memory in
:attr:`JacoEnv.script_memory`, which ``reset`` clears.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from ndp_il.envs.jaco import JacoEnv
from ndp_il.envs.jaco_scene import HOME_Q

GRASP_YAW_OFFSET: float = -0.30
"""Scripted grasps: pinch-site azimuth minus the cube face azimuth, rad, found by trials
(``docs/benchmarks.md``)."""


def _grasp_yaw(env: JacoEnv) -> float:
    """Pinch-site azimuth for a grasp of the cube's faces, the one nearest the current hand's.

    The thumb (finger 1) closes against the middle of fingers 2 and 3 along a line turned by
    :data:`GRASP_YAW_OFFSET` from the pinch site's ``x`` axis; that line is put square to a
    pair of cube faces.
    """
    rot = env.data.site_xmat[env._pinch].reshape(3, 3)
    hand_yaw = math.atan2(rot[1, 0], rot[0, 0])
    w, _, _, z = env.data.xquat[env._cube_body]
    base = 2.0 * math.atan2(z, w) + GRASP_YAW_OFFSET
    return base + round((hand_yaw - base) / (math.pi / 2)) * math.pi / 2


PICK_SCRIPT: dict[str, Any] = {"above": 8, "descend": 8, "close": 8, "lift_rate": 0.02,
                               "lift_to": 0.30, "hover": 0.06, "grasp_dz": -0.005}
"""Parameters of :func:`scripted_pick_action`: phase lengths in steps, the lift speed in m per
step, the lift height and the hover height above the cube centre, m."""


def _grasp_action(jaco: JacoEnv, t: int, p: dict[str, Any]) -> np.ndarray:
    """Grasp phases shared by the scripted controllers, by step ``t``.

    ``t < above``: pinch site ``hover`` above the cube's start centre, fingers open;
    ``t < above + descend``: down to the cube centre height + ``grasp_dz``; afterwards: stay and
    close the fingers.
    """
    above, descend = p["above"], p["descend"]
    mem = jaco.script_memory
    if "cube0" not in mem:
        mem["cube0"] = jaco.cube_pos
        mem["yaw"] = _grasp_yaw(jaco)
    cube0 = mem["cube0"]
    if t < above:
        pos, finger = cube0 + [0.0, 0.0, p["hover"]], -1.0
    else:
        pos, finger = cube0 + [0.0, 0.0, p["grasp_dz"]], (-1.0 if t < above + descend else 1.0)
    if t <= above + descend or "q_grasp" not in mem:
        mem["q_grasp"] = jaco.solve_ik(pos, mem["yaw"], q_init=mem.get("q_grasp"))
    return jaco.action_towards(mem["q_grasp"], finger)


def scripted_pick_action(env: gym.Env, params: dict[str, Any] | None = None) -> np.ndarray:
    """A scripted Pick controller: above the cube, open, descend, close, lift.

    Phases by step ``t`` (lengths in :data:`PICK_SCRIPT`): pinch site 6 cm above the cube
    centre with the fingers open, down to 5 mm below the cube centre (``grasp_dz``; the
    knuckles then rest on the cube's top face), close, then lift along a vertical
    line at 2 cm per step (0.4 m/s) up to 0.3 m. The hand azimuth squares the finger closing
    line to the cube faces (:data:`GRASP_YAW_OFFSET`).

    Args:
        env: A :class:`JacoPickEnv` (or a wrapper of one) after ``reset``.
        params: Overrides of :data:`PICK_SCRIPT` entries.

    Returns:
        ``(7,)`` float32 action.
    """
    jaco = env.unwrapped
    p = {**PICK_SCRIPT, **(params or {})}
    t = jaco.step_count
    t_lift = p["above"] + p["descend"] + p["close"]
    if t < t_lift:
        return _grasp_action(jaco, t, p)
    mem = jaco.script_memory
    cube0 = mem["cube0"]
    lift = min(p["lift_to"], cube0[2] + p["grasp_dz"] + p["lift_rate"] * (t - t_lift + 1))
    mem["q_lift"] = jaco.solve_ik(
        np.array([cube0[0], cube0[1], lift]), mem["yaw"], q_init=mem.get("q_lift", mem["q_grasp"])
    )
    return jaco.action_towards(mem["q_lift"], 1.0)


THROW_SCRIPT: dict[str, Any] = {
    "above": 5,
    "descend": 5,
    "close": 6,
    "hover": 0.06,
    "grasp_dz": -0.005,
    "windup_steps": 4,
    "windup": (0.0, -0.237, -0.037, 0.0, -0.386, 0.0),
    "swing": (0.0, 0.995, -1.0, 0.0, 0.362, 0.0),
    "release": 5,
    "follow": 2,
    "aim": -0.0152,
}
"""Parameters of :func:`scripted_throw_action`: grasp phase lengths in steps, hover height and
grasp depth (as :data:`PICK_SCRIPT`), the wind-up length in steps, the wind-up offset of the
six arm joints from the grasp pose (rad; ``joint_1`` is set by the aim instead), their swing
rates (in units of ``max_delta`` per step), the swing step at which the fingers open, the
swing steps after that, and the ``joint_1`` offset from the bin azimuth (rad). Found by a
cross-entropy search (20 rounds of 30 candidates on 12 random seeds each)."""


def scripted_throw_action(env: gym.Env, params: dict[str, Any] | None = None) -> np.ndarray:
    """A scripted Throw controller: grasp, wind up, swing, release towards the bin.

    Phases (lengths in :data:`THROW_SCRIPT`): the grasp of :func:`scripted_pick_action`
    (hover, descend, close), then the wind-up pose (grasp pose + ``windup``, with ``joint_1``
    turned towards the bin), a swing of all joints at constant target rates
    ``max_delta * swing``, the fingers opening ``release`` steps into the swing, a stop
    ``follow`` steps later, and a hold. Tuned for the default ``max_delta`` (0.2 rad) and
    servo gains; the cube actually slips out of the fingertips one step before they open.

    Args:
        env: A :class:`JacoThrowEnv` (or a wrapper of one) after ``reset``.
        params: Overrides of :data:`THROW_SCRIPT` entries.

    Returns:
        ``(7,)`` float32 action.
    """
    jaco = env.unwrapped
    p = {**THROW_SCRIPT, **(params or {})}
    t = jaco.step_count
    t_windup = p["above"] + p["descend"] + p["close"]
    if t < t_windup:
        return _grasp_action(jaco, t, p)
    mem = jaco.script_memory
    if "q_windup" not in mem:
        windup = mem["q_grasp"] + np.asarray(p["windup"], dtype=np.float64)
        bin_pos = jaco.bin_pos
        windup[0] = HOME_Q[0] + p["aim"] - math.atan2(bin_pos[1], bin_pos[0])
        mem["q_windup"] = windup
    t_swing = t_windup + p["windup_steps"]
    t_release = t_swing + p["release"]
    if t < t_swing:
        return jaco.action_towards(mem["q_windup"], 1.0)
    finger = 1.0 if t < t_release else -1.0
    if t < t_release + p["follow"]:
        return np.append(np.asarray(p["swing"], dtype=np.float64), finger).astype(np.float32)
    return np.append(np.zeros(6), finger).astype(np.float32)
