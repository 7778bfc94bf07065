"""One observation layout: s split into observation.state / environment_state and back."""

import numpy as np
import pytest
import torch

from ndp_il.core.errors import NdpError
from ndp_il.envs.observation_layout import (
    ENVIRONMENT_KEY,
    STATE_KEY,
    ObservationLayout,
)
from ndp_il.envs.registry import task_spec
from ndp_il.evaluation.robots import task_observation_order


@pytest.mark.parametrize("task", ["throw", "push"])
@pytest.mark.parametrize("split", [True, False])
def test_split_then_join_gives_s_back_in_numpy_and_torch(task, split):
    spec = task_spec(task)
    layout = ObservationLayout.of_task(spec, split=split)
    s = np.random.default_rng(0).normal(size=(4, spec.obs_dim)).astype(np.float32)
    parts = layout.split(s)
    assert set(parts) == ({STATE_KEY, ENVIRONMENT_KEY} if split else {STATE_KEY})
    if split:
        np.testing.assert_array_equal(parts[STATE_KEY], s[:, list(spec.robot_index)])
        np.testing.assert_array_equal(parts[ENVIRONMENT_KEY], s[:, list(spec.environment_index)])
        assert parts[STATE_KEY].flags.c_contiguous
    np.testing.assert_array_equal(layout.join(parts), s)
    torch_parts = layout.split(torch.from_numpy(s))
    assert torch.equal(layout.join(torch_parts), torch.from_numpy(s))
    concatenated = np.concatenate([parts[key] for key in layout.keys], axis=1)
    np.testing.assert_array_equal(concatenated, s[:, list(layout.order)])


def test_the_layout_of_a_dataset_of_no_task_concatenates():
    layout = ObservationLayout.of_features(3, 2)
    parts = {STATE_KEY: np.ones((2, 3)), ENVIRONMENT_KEY: np.zeros((2, 2))}
    np.testing.assert_array_equal(layout.join(parts), [[1, 1, 1, 0, 0]] * 2)
    assert layout.sizes == (3, 2) and layout.order == (0, 1, 2, 3, 4)


def test_a_datasets_sizes_pick_its_layout_or_are_refused():
    spec = task_spec("throw")
    robot, environment = len(spec.robot_index), len(spec.environment_index)
    assert ObservationLayout.for_sizes(spec, robot, environment).has_environment
    assert not ObservationLayout.for_sizes(spec, spec.obs_dim, 0).has_environment
    with pytest.raises(NdpError, match=f"do not fit throw: it stores {robot} and {environment}"):
        ObservationLayout.for_sizes(spec, robot, 0)
    with pytest.raises(NdpError, match="each of the 3 entries of s once"):
        ObservationLayout(3, (0, 1), (1,))


def test_evaluation_of_a_policy_of_no_task_reorders_by_the_layout():
    spec = task_spec("push")
    split = {"state_dim": len(spec.robot_index), "environment_dim": len(spec.environment_index),
             "act_dim": spec.act_dim}
    assert task_observation_order(split, "push") == (*spec.robot_index, *spec.environment_index)
    whole = {"state_dim": spec.obs_dim, "environment_dim": 0, "act_dim": spec.act_dim}
    assert task_observation_order(whole, "push") is None
    with pytest.raises(NdpError, match="the checkpoint's features do not match push"):
        task_observation_order({**split, "act_dim": 7}, "push")


def test_collection_and_the_reader_use_the_same_layout(pick_demos):
    import json

    from ndp_il.data.robot_dataset import load_robot_dataset

    spec = task_spec("pick")
    features = json.loads((pick_demos / "meta" / "info.json").read_text())["features"]
    layout = ObservationLayout.of_dataset(features, spec)
    assert {key: tuple(features[key]["shape"]) for key in layout.keys} == layout.shapes()
    assert features[STATE_KEY]["names"] == layout.names(spec.observation_names)[STATE_KEY]
    demos = load_robot_dataset(pick_demos)
    assert demos.states[0].shape[1] == spec.obs_dim
    assert demos.layout["state_dim"] == len(spec.robot_index)
