"""The MuJoCo simulator state of a task's env: ``x_sim = [qpos, qvel]`` (float64).

Collected datasets record ``x_sim`` per frame (feature ``sim_state``, before the action of that
frame, like ``s_t``) so that an exported robomimic file's ``states`` hold simulator states, not
a copy of the observation. ``qpos`` and ``qvel`` are those of the env's MuJoCo model (Jaco:
arm, fingers and the cube's free joint; Meta-World: the Sawyer arm, gripper and the task's
objects), in the model's joint order; :func:`sim_state_names` names every entry
(``qpos.<joint>`` for a one-dof joint, ``qpos.<joint>.<i>`` for free and ball joints).

What ``x_sim`` leaves out: the mocap targets (Meta-World's hand target, the Jaco bin's pose),
the actuator controls and the env's own bookkeeping (Jaco's servo targets ``q*``, the step
count), which live outside ``qpos`` / ``qvel``. :func:`set_sim_state` therefore restores the
bodies' configuration and velocities, not a whole episode to continue from.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ndp_il.core.errors import NdpError

_QPOS_SIZE = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}
_QVEL_SIZE = {mujoco.mjtJoint.mjJNT_FREE: 6, mujoco.mjtJoint.mjJNT_BALL: 3}


def _model_data(env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    base = env.unwrapped
    model, data = getattr(base, "model", None), getattr(base, "data", None)
    if not isinstance(model, mujoco.MjModel) or not isinstance(data, mujoco.MjData):
        raise NdpError(f"{type(base).__name__} has no MuJoCo model / data")
    return model, data


def sim_state(env) -> np.ndarray:
    """``x_sim = [qpos, qvel]`` of ``env`` now, a float64 copy of length ``nq + nv``."""
    _, data = _model_data(env)
    return np.concatenate([data.qpos, data.qvel]).astype(np.float64)


def sim_state_names(env) -> list[str]:
    """A name per entry of :func:`sim_state`: ``qpos.<joint>[.<i>]`` then ``qvel.<joint>[.<i>]``."""
    model, _ = _model_data(env)
    names: dict[str, list[str]] = {"qpos": [], "qvel": []}
    for j in range(model.njnt):
        joint = model.joint(j).name or f"joint{j}"
        kind = int(model.jnt_type[j])
        for part, sizes in (("qpos", _QPOS_SIZE), ("qvel", _QVEL_SIZE)):
            size = sizes.get(kind, 1)
            names[part] += ([f"{part}.{joint}"] if size == 1
                            else [f"{part}.{joint}.{i}" for i in range(size)])
    if len(names["qpos"]) != model.nq or len(names["qvel"]) != model.nv:
        raise NdpError(f"cannot name the state of {type(env.unwrapped).__name__}")
    return names["qpos"] + names["qvel"]


def set_sim_state(env, state: np.ndarray) -> None:
    """Put ``x_sim`` back into ``env``'s simulation (then ``mj_forward``).

    Raises:
        NdpError: When ``state`` does not have ``nq + nv`` entries.
    """
    model, data = _model_data(env)
    state = np.asarray(state, dtype=np.float64).reshape(-1)
    if len(state) != model.nq + model.nv:
        raise NdpError(f"a simulator state of this env has {model.nq + model.nv} entries "
                       f"(qpos {model.nq} + qvel {model.nv}), got {len(state)}")
    data.qpos[:] = state[:model.nq]
    data.qvel[:] = state[model.nq:]
    mujoco.mj_forward(model, data)
