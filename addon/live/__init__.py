"""Live mode: real IMUs on serial ports drive an armature at 60 Hz (docs/live.md).

No bpy: protocols (parsers, sample conversion), calibration, frames (the [N, 15] model
input), ticks (samples -> 60 Hz ticks), direct (orientation-only predictor), session (the
pure per-tick step), take (the raw take file), readers (serial threads), bindings (ports ->
sites), emulate (virtual -> real sensor readings, for replays). Blender glue, main thread
only: apply (poses and actions), loop (timer / headless driver), builder, settings,
operators, panel, bench.
"""
