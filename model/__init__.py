"""Pure torch, never bpy: one package per pipeline stage (docs/architecture.md), each importing
only the stages below it: base < output < root < synthesis < network < training."""
