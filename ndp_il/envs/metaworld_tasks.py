"""Meta-World Push, Soccer and Faucet (metaworld 3.1.1, Sawyer arm) with a fresh goal per episode.

Notation (as in the NDP paper). ``s`` is the observation, ``a`` the action and ``y`` the robot
state a Dynamic Movement Primitive acts on: here the end-effector position ``s[0:3]`` (the
action moves a mocap target, so ``a[0:3]`` is a bounded Cartesian step of ``y``).

Tasks (:data:`METAWORLD_TASKS`): ``push`` = ``push-v3`` (push the puck to the goal),
``soccer`` = ``soccer-v3`` (push the ball into the goal), ``faucet`` = ``faucet-open-v3``
(turn the faucet handle open), each made with ``gym.make("Meta-World/MT1", env_name=...)``.

Observation ``s``: ``Box((39,), float32)`` (Meta-World gives float64; cast here), fully
observable (MT1 shows the goal):

==========  ====  ========================================================================
slice       size  content
==========  ====  ========================================================================
0:3         3     end-effector (hand) position, m
3           1     gripper opening: finger distance / 0.1 m, clipped to [0, 1]
4:11        7     first object: position (3) and quaternion (4)
11:18       7     second object (zeros where the task has one object)
18:36       18    the previous step's ``s[0:18]`` (frame stacking)
36:39       3     goal position, m
==========  ====  ========================================================================

Action ``a``: ``Box(-1, 1, (4,), float32)``: ``a[0:3]`` moves the hand's mocap target by
``a * 1 cm`` per step (clipped to the workspace), ``a[3]`` is the gripper effort (-1 open,
+1 close). One step is 5 physics steps of 2.5 ms (80 Hz).

Goals. metaworld's ``MT1`` pre-computes 50 goal vectors (object and goal positions) from
``seed`` and its ``RandomTaskSelectWrapper`` picks one of them at every reset. This module
asks for one (``num_goals=1``, restoring metaworld's module global afterwards), sets it once
(to fix the task's observability), switches that sampling off and lets the environment draw a
NEW goal vector at every reset from its own seeded generator (``seeded_rand_vec``), so goals
are not limited to 50. Seeding: ``seed`` passed to
:func:`make_metaworld_env` seeds the generator (and the action space); ``reset(seed=s)``
re-seeds it with ``s`` (Meta-World's own ``reset`` ignores ``seed``, so the wrapper calls its
``seed(s)``). The same seed gives the same first observation and, with the same actions, the
same rollout.

Episodes, rewards, success. The reward is Meta-World's v2 reward (in [0, 10]). Episodes are
truncated after ``max_steps`` steps (default 500, as Meta-World). ``info["is_success"] =
bool(info["success"])``, the task predicate on the current state (what Stable-Baselines3
reads); ``info["success_once"]`` is whether it has held at any step of the episode so far
(Meta-World's own evaluation counts that, stopping an episode at its first success, which
``terminate_on_success=True`` does).

Scripted policies. :func:`scripted_policy` returns a hand-written policy for a task:
metaworld's own ``SawyerPushV3Policy`` and ``SawyerFaucetOpenV3Policy``, and our
:class:`SoccerDribblePolicy` for Soccer; ``policy.get_action(s)`` gives an action; a
cross-check that success is reachable and the experts' warm start.

Rendering. ``render_mode="rgb_array"`` with ``camera_name`` (default ``"corner"``) makes
``render()`` return ``(height, width, 3)`` uint8 frames. Meta-World mounts its ``corner``
cameras upside down (their image ``up`` axis points below the horizon), so the wrapper turns
such frames by 180 degrees (``upright=True``). This module sets ``MUJOCO_GL=egl``
(and ``PYOPENGL_PLATFORM`` to match) unless already set; it only takes effect if this module
is imported before anything imports ``mujoco``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

METAWORLD_TASKS: dict[str, str] = {
    "push": "push-v3",
    "soccer": "soccer-v3",
    "faucet": "faucet-open-v3",
}
"""Our task names -> Meta-World v3 environment names."""
OBS_DIM: int = 39
"""Length of the Meta-World observation."""
ACT_DIM: int = 4
"""Length of the Meta-World action."""


def _ensure_registered() -> None:
    """Import metaworld, which registers ``Meta-World/MT1`` with gymnasium."""
    import metaworld  # noqa: F401  (the import registers the ids)


def _find_wrapper(env: gym.Env, name: str) -> gym.Env | None:
    """The first wrapper in ``env``'s chain whose class is called ``name``, else None."""
    layer: Any = env
    while layer is not None:
        if type(layer).__name__ == name:
            return layer
        layer = getattr(layer, "env", None)
    return None


class MetaWorldTask(gym.Wrapper):
    """Meta-World env with fresh seeded goals, float32 observations, ``is_success``, truncation.

    Args:
        env: The env returned by ``gym.make("Meta-World/MT1", env_name=...)``.
        max_steps: Truncate after this many steps.
        upright: Turn rendered frames by 180 degrees where the camera is mounted upside down.
        noise_scale: Widens (or narrows) the task's object and goal start ranges about their
            centres by this factor: 2 gives the robustness study's harder start distribution
            (twice the position noise); 1 leaves Meta-World's ranges as they are.
    """

    def __init__(self, env: gym.Env, max_steps: int = 500, upright: bool = True,
                 noise_scale: float = 1.0) -> None:
        super().__init__(env)
        self.upright = upright
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if not noise_scale >= 0:
            raise ValueError(f"noise_scale must be >= 0, got {noise_scale}")
        self.noise_scale = float(noise_scale)
        self.max_steps = int(max_steps)
        base = env.unwrapped
        base.max_path_length = max(self.max_steps, 1)
        selector = _find_wrapper(env, "RandomTaskSelectWrapper")
        if selector is not None:
            base.set_task(selector.tasks[0])
            selector.toggle_sample_tasks_on_reset(False)
        base._freeze_rand_vec = False
        base.seeded_rand_vec = True
        if self.noise_scale != 1.0:
            space = base._random_reset_space
            centre, half = (space.high + space.low) / 2, (space.high - space.low) / 2
            base._random_reset_space = gym.spaces.Box(centre - self.noise_scale * half,
                                                      centre + self.noise_scale * half,
                                                      dtype=np.float64)
        inner = base.sawyer_observation_space  # recomputed for the task's observability
        self.observation_space = gym.spaces.Box(
            inner.low.astype(np.float32), inner.high.astype(np.float32), dtype=np.float32
        )
        self.action_space = env.action_space
        self._steps = 0
        self._success_once = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode with a new goal (re-seeding the goal generator if ``seed``).

        Args:
            seed: Re-seeds the environment's generator (goals) and its action space.
            options: Passed on (Meta-World ignores them).

        Returns:
            ``(s, info)`` with ``s`` float32 (39,).
        """
        if seed is not None:
            self.env.unwrapped.seed(int(seed))
        obs, info = self.env.reset(options=options)
        self._steps = 0
        self._success_once = False
        info = dict(info)
        info["is_success"] = False
        info["success_once"] = False
        return np.asarray(obs, dtype=np.float32), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One Meta-World step; adds ``is_success`` and ``success_once``, truncates.

        Args:
            action: ``(4,)`` in ``[-1, 1]``.

        Returns:
            ``(s, r, terminated, truncated, info)``.
        """
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        success = bool(info.get("success", 0.0))
        self._success_once = self._success_once or success
        info = dict(info)
        info["is_success"] = success
        info["success_once"] = self._success_once
        truncated = bool(truncated) or self._steps >= self.max_steps
        return np.asarray(obs, dtype=np.float32), float(reward), bool(terminated), truncated, info

    def render(self) -> Any:
        """The frame of the inner env, turned upright if the camera is mounted upside down.

        Meta-World's ``corner`` cameras have their image ``up`` axis pointing below the horizon,
        so their frames come out rotated by 180 degrees; with ``upright`` they are turned back.
        """
        frame = self.env.render()
        if not self.upright or not isinstance(frame, np.ndarray) or frame.ndim < 2:
            return frame
        base = self.env.unwrapped
        renderer = getattr(base, "mujoco_renderer", None)
        cam_id = getattr(renderer, "camera_id", None)
        if cam_id is None or cam_id < 0:
            return frame
        up_z = base.data.cam_xmat[cam_id].reshape(3, 3)[2, 1]
        return np.ascontiguousarray(frame[::-1, ::-1]) if up_z < 0 else frame


def make_metaworld_env(
    task: str,
    seed: int | None = None,
    render_mode: str | None = None,
    max_steps: int = 500,
    camera_name: str = "corner",
    width: int = 480,
    height: int = 480,
    terminate_on_success: bool = False,
    upright: bool = True,
    noise_scale: float = 1.0,
) -> MetaWorldTask:
    """Make one of the Meta-World tasks (see the module docstring for spaces and goals).

    Args:
        task: ``push``, ``soccer`` or ``faucet``.
        seed: Seeds goals and the action space (None: unseeded).
        render_mode: None or ``"rgb_array"`` (or ``"depth_array"``).
        max_steps: Episode length (truncation).
        camera_name: Meta-World camera for rendering: ``corner``, ``corner2``, ``corner3``,
            ``topview``, ``behindGripper``, ``gripperPOV``.
        width: Frame width, px.
        height: Frame height, px.
        terminate_on_success: End an episode (terminated) at its first success.
        upright: Turn frames of upside-down cameras by 180 degrees.
        noise_scale: Scale of the object / goal start ranges (see :class:`MetaWorldTask`).

    Returns:
        The wrapped environment.

    Raises:
        ValueError: For an unknown ``task``.
    """
    if task not in METAWORLD_TASKS:
        raise ValueError(f"unknown Meta-World task {task!r}; choose from {sorted(METAWORLD_TASKS)}")
    _ensure_registered()
    kwargs: dict[str, Any] = {"max_episode_steps": int(max_steps),
                              "terminate_on_success": terminate_on_success}
    if render_mode is not None:
        kwargs.update(render_mode=render_mode, camera_name=camera_name, width=width, height=height)
    import metaworld

    n_goals = metaworld._N_GOALS
    try:  # one pre-computed goal, not 50: the wrapper draws fresh goals anyway (~50x faster)
        env = gym.make(
            "Meta-World/MT1", env_name=METAWORLD_TASKS[task], seed=seed, num_goals=1,
            disable_env_checker=True, **kwargs,
        )
    finally:  # ``num_goals`` sets a module global in metaworld: put it back
        metaworld._N_GOALS = n_goals
    return MetaWorldTask(env, max_steps=max_steps, upright=upright, noise_scale=noise_scale)


SOCCER_SCRIPT: dict[str, float] = {"back": 0.05, "tol": 0.01, "enter": 0.03, "through": 0.06,
                                   "z": 0.03, "z_travel": 0.1, "v_push": 0.3, "lead": 1.0,
                                   "gain": 25.0}
"""Parameters of :class:`SoccerDribblePolicy` (m, m per step, steps; ``gain`` in action units
per m)."""


class SoccerDribblePolicy:
    """A closed-loop Soccer controller that dribbles the ball along the ball-to-goal line.

    Meta-World's ``SawyerSoccerV3Policy`` pushes along the table axes and, as the ball rolls
    almost without friction, knocks it to and fro across its 5 cm alignment band (its success
    rate and this one's are in docs/robots.md). This one works on the line from
    the ball to the goal instead. With ``b`` the ball position ``lead`` steps ahead (from
    the ball's velocity ``v``, the difference of the two stacked frames) and ``d`` the unit
    vector from ``b`` to the goal (all in the table plane):

    * when the hand is ``enter`` behind ``b`` along ``d`` and within ``tol`` of the line, it
      pushes through the ball (towards ``b + through d``) at table height, at most ``v_push``
      (0.3 cm per step, so that the ball rolls slowly and stays steerable);
    * otherwise it moves to the approach point ``b - back d``, travelling at ``z_travel``
      (above the ball) and lowering only over that point;
    * its commanded motion is ``gain (target - hand)`` scaled as one vector (no per-axis
      clipping, which would bend the push direction) plus ``v`` fed forward, so that it keeps
      up with a rolling ball; the gripper stays closed.
    """

    def __init__(self, **params: float) -> None:
        unknown = set(params) - set(SOCCER_SCRIPT)
        if unknown:
            raise ValueError(f"unknown SoccerDribblePolicy parameters {sorted(unknown)}")
        self.params = {**SOCCER_SCRIPT, **params}

    def get_action(self, obs: np.ndarray) -> np.ndarray:
        """The action ``(4,)`` float32 for a Soccer observation ``(39,)``."""
        p = self.params
        obs = np.asarray(obs, dtype=np.float64)
        hand, ball, goal = obs[0:3], obs[4:7], obs[36:39]
        vel = ball[:2] - obs[22:24]
        ahead = ball[:2] + p["lead"] * vel
        to_goal = goal[:2] - ahead
        d = to_goal / (np.linalg.norm(to_goal) + 1e-9)
        rel = hand[:2] - ahead
        along = float(rel @ d)
        off_line = float(np.linalg.norm(rel - along * d))
        approach = ahead - p["back"] * d
        v_max = 1.0
        if along < -p["enter"] and off_line < p["tol"] and hand[2] < p["z"] + 0.02:
            target = np.r_[ahead + p["through"] * d, p["z"]]
            v_max = p["v_push"]
        else:
            above = np.linalg.norm(hand[:2] - approach) <= p["tol"]
            target = np.r_[approach, p["z"] if above else p["z_travel"]]
        move = p["gain"] * (target - hand)
        move[:2] += vel * 100.0  # the ball's motion in action units (1 cm per unit)
        largest = float(np.abs(move).max())
        if largest > v_max:
            move *= v_max / largest
        return np.r_[move, 1.0].astype(np.float32)


def scripted_policy(task: str) -> Any:
    """A hand-written policy for ``task`` (``get_action(s) -> a``).

    Push and Faucet: Meta-World's own (``SawyerPushV3Policy``, ``SawyerFaucetOpenV3Policy``).
    Soccer: :class:`SoccerDribblePolicy` (Meta-World's ``SawyerSoccerV3Policy`` succeeds too
    rarely to clone a 0.9 expert from).

    Args:
        task: ``push``, ``soccer`` or ``faucet``.

    Returns:
        An object with ``get_action(s)``.
    """
    from metaworld.policies import SawyerFaucetOpenV3Policy, SawyerPushV3Policy

    policies = {"push": SawyerPushV3Policy, "soccer": SoccerDribblePolicy,
                "faucet": SawyerFaucetOpenV3Policy}
    if task not in policies:
        raise ValueError(f"unknown Meta-World task {task!r}; choose from {sorted(policies)}")
    return policies[task]()
