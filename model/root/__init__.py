"""Root motion: contact and velocity labels (contacts), the fused translation (translation),
planted feet (footlock), the zero-velocity update (stillness), the lag-free offline filter
(zerophase) and the root metrics. Entry point: ``translation.current_outputs`` (a take's poses,
contacts and velocities), then ``translation.fuse``."""
