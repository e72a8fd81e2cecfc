"""The bpy-free core: everything between the serial bytes and the pose tensor.

protocols (parsers, sample conversion), calibration, frames (the [N, 15] model input),
ticks (samples -> 60 Hz ticks), session (the pure per-tick step), take (the raw take
file), readers (serial threads), loop (the driver; Blender's timers are passed in),
portmap (ports -> sites), predictor (checkpoint -> streaming predictor); devices/
(serial parsers, emulator), sim/ (virtual -> real sensor readings); paths, torch_env,
train_job (Blender folders are passed in), charts (SVG).
"""
