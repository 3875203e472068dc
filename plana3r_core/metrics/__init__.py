"""Evaluation metrics: depth, relative pose, Chamfer / F-score, plane segmentation and plane recall.

Conventions are stated in each module and in docs/planes.md; units are metres, angles in degrees.
"""

from plana3r_core.metrics.depth import DepthMetrics, depth_metrics
from plana3r_core.metrics.plane_recall import (
    PlaneRecall,
    labels_to_planetr,
    plane_recall_depth,
    plane_recall_normal,
    plane_recall_offset,
)
from plana3r_core.metrics.pointcloud import ChamferFScore, chamfer_fscore, sample_rectangles
from plana3r_core.metrics.pose import PoseErrors, PoseSummary, relative_pose_error, summarize_pose
from plana3r_core.metrics.segmentation import evaluate_masks, labels_to_masks, segmentation_metrics

__all__ = [
    "ChamferFScore",
    "DepthMetrics",
    "PlaneRecall",
    "PoseErrors",
    "PoseSummary",
    "chamfer_fscore",
    "depth_metrics",
    "evaluate_masks",
    "labels_to_masks",
    "labels_to_planetr",
    "plane_recall_depth",
    "plane_recall_normal",
    "plane_recall_offset",
    "relative_pose_error",
    "sample_rectangles",
    "segmentation_metrics",
    "summarize_pose",
]
