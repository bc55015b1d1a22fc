//! The differentiable tile rasterizer.
