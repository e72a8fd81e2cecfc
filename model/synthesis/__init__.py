"""Armature motion -> IMU streams: Eqs. 1-3 (imu), 60 Hz resampling, the clip (synthesis), sensor
placement and bone names, the canonical pose driven onto a rig (drive), and the fidelity spectra.
Entry point: ``synthesis.synthesize``."""
