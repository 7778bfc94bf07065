"""What a robot policy knows of its data: the layout of ``s`` and ``a``, and its DMP state ``y``.

Notation: ``s`` the observation (the robot's entries, then or among them the environment's:
objects and goals), ``a`` the action, ``y`` the DMP state in action units ``u``
(:class:`~ndp_il.envs.registry.DMPState`), ``k`` NDP's replanning interval, ``T`` the episode
length.

A :class:`PolicySpec` comes either from one of the tasks (:func:`task_policy_spec`: the
dataset names a task of the registry) or from a dataset's features alone
(:func:`feature_policy_spec`: any LeRobot dataset with ``observation.state``, ``action`` and
optionally ``observation.environment_state``, ``s`` = their concatenation). Which ``y`` a
policy uses is its ``y`` option (:data:`Y_CHOICES`):

- ``task``: the task's own ``y`` (stepped joint or hand targets plus the command), only where
  the dataset names a task;
- ``action``: ``y = a``, every action entry an absolute target started at the previous action
  with its velocity, the inverse controller the identity (:meth:`DMPState.absolute`); the
  policy then works in *normalised* actions, ``u = (a - mean_a) / std_a`` with the training
  split's statistics, because absolute targets (radians, metres, grip widths) are not scaled
  to ``[-1, 1]`` as the paper's actions are;
- ``auto``: ``task`` where the dataset names a task, ``action`` otherwise.

Decisions: a spec from features has no episode-length rule but the longest demonstration
(CNN-DMP's ``T``) and NDP's ``k`` defaults to the paper's robot setting (5); actions are
clipped to ``[-1, 1]`` only for a task (its env clips there); ``y = action`` is refused where
the actions are marked as steps (a task whose ``y`` has stepped coordinates, or an action
named ``delta...`` in the dataset's features), because an absolute target's DMP would
integrate increments.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import DMPState, task_spec

Y_CHOICES = ("auto", "task", "action")
FEATURE_DEFAULT_K = 5
"""NDP's ``k`` for data of no task: the paper's robot setting (k = 5)."""


@dataclass(frozen=True)
class PolicySpec:
    """The layout a robot policy is built for (see the module docstring).

    Attributes:
        task: The task it comes from, or None (a dataset's features).
        y_source: ``"task"`` or ``"action"`` (:data:`Y_CHOICES`, resolved).
        obs_dim: Length of ``s``.
        act_dim: Length of ``a``.
        environment_index: The entries of ``s`` about objects and goals (an image policy
            sees only the others).
        y: The DMP state and its inverse controller.
        command_index: The task's absolute command entry of ``a`` (after the stepped ones), or
            None for data of no task.
        binary_command: Whether that command is an open / close switch (the Jaco fingers).
        default_k: NDP's ``k`` when none is given.
        max_steps: Episode length ``T`` (CNN-DMP plans one DMP over it).
        clip: Whether actions are clipped to ``[-1, 1]`` (as a task's env clips them).
    """

    task: str | None
    y_source: str
    obs_dim: int
    act_dim: int
    environment_index: tuple[int, ...]
    y: DMPState
    command_index: int | None
    binary_command: bool
    default_k: int
    max_steps: int
    clip: bool

    @property
    def robot_index(self) -> tuple[int, ...]:
        """The entries of ``s`` about the robot itself."""
        hidden = set(self.environment_index)
        return tuple(i for i in range(self.obs_dim) if i not in hidden)

    @property
    def normalize_actions(self) -> bool:
        """Whether the policy works in normalised actions (``y = a``)."""
        return self.y_source == "action"

    def to_dict(self) -> dict:
        """JSON-ready (the checkpoint's ``policy_spec``)."""
        out = asdict(self)
        out["environment_index"] = list(self.environment_index)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> PolicySpec:
        """Rebuild from :meth:`to_dict` (a checkpoint's record)."""
        try:
            fields = dict(data)
            fields["y"] = DMPState(**fields["y"])
            fields["environment_index"] = tuple(int(i) for i in fields["environment_index"])
            return cls(**fields)
        except (KeyError, TypeError, ValueError) as err:
            raise NdpError(f"unreadable policy spec in the checkpoint ({err})") from None


def task_policy_spec(task: str, y: str = "task") -> PolicySpec:
    """The spec of a registry task, with the task's ``y`` or ``y = a``.

    Raises:
        NdpError: For an unknown task, an unknown ``y``, or ``y = action`` where the task's
            actions are steps.
    """
    check_y_choice(y)
    spec = task_spec(task)
    if y == "action":
        check_absolute_actions((), spec)
        dmp = DMPState.absolute(spec.act_dim)
    else:
        dmp = spec.y
    return PolicySpec(task=task, y_source="action" if y == "action" else "task",
                      obs_dim=spec.obs_dim, act_dim=spec.act_dim,
                      environment_index=tuple(spec.environment_index), y=dmp,
                      command_index=spec.y.n_delta, binary_command=spec.binary_command,
                      default_k=spec.default_k,
                      max_steps=spec.max_steps, clip=True)


def check_absolute_actions(action_names, spec=None) -> None:
    """Refuse (one line) actions that are steps, for a DMP with ``y = a``.

    Steps are a task's stepped coordinates (``spec.y.n_delta``) or, in data of no task,
    action entries named ``delta...``. An MLP, which integrates nothing, takes them.
    """
    if spec is not None and spec.y.n_delta:
        raise NdpError(f"y=action assumes absolute actions, but {spec.name}'s "
                       f"a[:{spec.y.n_delta}] are steps of a target; use y=task (or y=auto)")
    marked = [str(name) for name in action_names if "delta" in str(name).lower()]
    if marked:
        raise NdpError(f"y=action assumes absolute actions, but the dataset names its actions "
                       f"as steps ({', '.join(marked[:3])}); a DMP over them would integrate "
                       f"increments")


def feature_policy_spec(state_dim: int, environment_dim: int, act_dim: int, max_steps: int,
                        *, action_names: tuple[str, ...] = (), y: str = "action",
                        integrates_actions: bool = True) -> PolicySpec:
    """The spec of a dataset of no task: ``s = [observation.state, environment_state]``, ``y = a``.

    Raises:
        NdpError: For ``y = task`` (there is no task), or, for a policy that integrates its
            actions (a DMP), actions whose names mark them as steps.
    """
    check_y_choice(y)
    if y == "task":
        raise NdpError("y=task needs a dataset of one of the tasks; this one names none (its "
                       "meta/ndp_il.json or task text): use y=action (or y=auto)")
    if integrates_actions:
        check_absolute_actions(action_names)
    if min(state_dim, act_dim, max_steps) < 1 or environment_dim < 0:
        raise NdpError(f"a robot dataset needs observation.state and action entries and one "
                       f"frame; got state {state_dim}, action {act_dim}, {max_steps} frames")
    return PolicySpec(task=None, y_source="action", obs_dim=state_dim + environment_dim,
                      act_dim=act_dim,
                      environment_index=tuple(range(state_dim, state_dim + environment_dim)),
                      y=DMPState.absolute(act_dim), command_index=None, binary_command=False,
                      default_k=FEATURE_DEFAULT_K, max_steps=max_steps, clip=False)


def resolve_policy_spec(y: str, task: str | None, layout: dict | None, *,
                        integrates_actions: bool = True) -> PolicySpec:
    """The spec for a ``y`` option (:data:`Y_CHOICES`), the data's task and its layout.

    Args:
        y: ``auto``, ``task`` or ``action``.
        task: The dataset's task, or None.
        layout: The data's sizes (:attr:`ndp_il.data.robot_dataset.RobotDemos.layout`:
            ``state_dim``, ``environment_dim``, ``act_dim``, ``max_steps``, ``action_names``);
            needed without a task, checked against the task with one.
        integrates_actions: Whether the policy integrates a DMP over the actions (actions
            named as steps are refused for it).

    Raises:
        NdpError: For a choice the data cannot have (one line), or a layout unlike the task's.
    """
    check_y_choice(y)
    if task is None:
        if layout is None:
            raise NdpError("a policy of no task needs the data's layout (its feature sizes)")
        return feature_policy_spec(int(layout["state_dim"]), int(layout["environment_dim"]),
                                   int(layout["act_dim"]), int(layout["max_steps"]),
                                   action_names=tuple(layout.get("action_names") or ()),
                                   y="action" if y == "auto" else y,
                                   integrates_actions=integrates_actions)
    spec = task_policy_spec(task, "task" if y == "auto" else y)
    if layout is not None:
        sizes = (int(layout["state_dim"]) + int(layout["environment_dim"]),
                 int(layout["act_dim"]))
        if sizes != (spec.obs_dim, spec.act_dim):
            raise NdpError(f"the data's observations and actions have {sizes[0]} and {sizes[1]} "
                           f"entries, {task}'s {spec.obs_dim} and {spec.act_dim}")
    return spec


def check_y_choice(y: str) -> None:
    """Refuse (one line) a ``y`` option that is not one of :data:`Y_CHOICES`."""
    if y not in Y_CHOICES:
        raise NdpError(f"unknown y {y!r}; choose one of {', '.join(Y_CHOICES)}")
