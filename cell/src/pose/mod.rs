//! The pose pipeline: point clouds, layered ICP, global registration, verification, metrics.
