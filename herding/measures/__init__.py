"""What is measured of a trial: containment, %OSC and the reward (``containment``), and the
behaviour measures that compare herders with humans (``behaviour``) and the distance between
two groups of trials on one measure (``distance``); MODEL.md §4–5."""

from herding.measures.behaviour import (
    MEASURES,
    SAMPLE_HOP_S,
    Measure,
    angular_sweep,
    behind_distance,
    herder_separation,
    herder_speed,
    label_agreement,
    pursued_targets,
    switch_rate,
    trial_measures,
)
from herding.measures.containment import (
    OSC_THRESHOLD_HZ,
    OSC_WINDOW_S,
    containment_fraction,
    frame_reward,
    herder_angles,
    inside,
    inside_xy,
    osc_fraction,
    oscillating,
    trial_return,
)
from herding.measures.distance import bootstrap_distances, pooled, wasserstein

__all__ = [
    "MEASURES",
    "OSC_THRESHOLD_HZ",
    "OSC_WINDOW_S",
    "SAMPLE_HOP_S",
    "Measure",
    "angular_sweep",
    "behind_distance",
    "bootstrap_distances",
    "containment_fraction",
    "frame_reward",
    "herder_angles",
    "herder_separation",
    "herder_speed",
    "inside",
    "inside_xy",
    "label_agreement",
    "osc_fraction",
    "oscillating",
    "pooled",
    "pursued_targets",
    "switch_rate",
    "trial_measures",
    "trial_return",
    "wasserstein",
]
