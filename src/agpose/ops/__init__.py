"""Point operations (pure PyTorch, batched) with the semantics of the PointNet++ CUDA kernels."""

from agpose.ops.points import (
    ball_query,
    farthest_point_sample,
    gather_points,
    knn,
    three_interpolate,
    three_nn,
)

__all__ = [
    "ball_query",
    "farthest_point_sample",
    "gather_points",
    "knn",
    "three_interpolate",
    "three_nn",
]
