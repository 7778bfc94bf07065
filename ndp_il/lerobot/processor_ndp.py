"""The pre / post processors of ``--policy.type=ndp``: batching, device, normalisation.

Built from LeRobot's own processor steps. Which features are normalised follows the policy's
``y`` (:func:`ndp_il.lerobot.configuration_ndp.NDPConfig.resolve`): mean / std of the
state, environment state and action from the dataset's statistics for ``y = a``; identity
for the task's ``y`` (the network normalises its own input there). The post-processor undoes
the action's normalisation and returns the action on the CPU.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from lerobot.utils.constants import (
    POLICY_POSTPROCESSOR_DEFAULT_NAME,
    POLICY_PREPROCESSOR_DEFAULT_NAME,
)

from ndp_il.lerobot.configuration_ndp import NDPConfig


def make_ndp_pre_post_processors(
    config: NDPConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
           PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    """The processors LeRobot runs around :class:`ndp_il.lerobot.modeling_ndp.NDPPolicy`."""
    features = {**config.input_features, **config.output_features}
    before = [
        RenameObservationsProcessorStep(rename_map={}),
        AddBatchDimensionProcessorStep(),
        DeviceProcessorStep(device=config.device),
        NormalizerProcessorStep(features=features, norm_map=config.normalization_mapping,
                                stats=dataset_stats, device=config.device),
    ]
    after = [
        UnnormalizerProcessorStep(features=config.output_features,
                                  norm_map=config.normalization_mapping, stats=dataset_stats),
        DeviceProcessorStep(device="cpu"),
    ]
    return (
        PolicyProcessorPipeline[dict[str, Any], dict[str, Any]](
            steps=before, name=POLICY_PREPROCESSOR_DEFAULT_NAME),
        PolicyProcessorPipeline[PolicyAction, PolicyAction](
            steps=after, name=POLICY_POSTPROCESSOR_DEFAULT_NAME,
            to_transition=policy_action_to_transition, to_output=transition_to_policy_action),
    )
