"""What every stage shares: the canonical skeleton, rotations and FK, retargeting, the dataset
file's format, constants and config, errors and safe file writes, the pelvis heading frame, the
input low-pass, 9-tuple maths and the tracer. Imports nothing from the other stages."""
