"""The bpy-free core: everything between the serial bytes and the pose tensor.

protocols (parsers, sample conversion), calibration, frames (the [N, 15] model input),
ticks (samples -> 60 Hz ticks), session (the pure per-tick step), take (the raw take
file), readers (serial threads), worker (the inference thread), loop (the driver; Blender's
timers are passed in), rootmotion (live root translation), portmap (ports -> sites);
devices/ (serial parsers, emulator), sim/ (virtual -> real sensor readings); and the host:
paths, torch_env (finding or installing PyTorch), train_job (Blender folders are passed in),
progress, options. File formats live in addon/formats.
"""
