"""Serial IMU protocols, timing and a device emulator; pure Python, never imports bpy."""
