"""Root motion: contact and velocity labels (contacts), the fused translation (translation),
planted feet (footlock, with base/stillness.py's zero-velocity update) and the root metrics.
Entry point: ``translation.current_outputs`` (a take's poses, contacts and velocities), then
``translation.fuse``."""
