"""The stacked dual-attention network (networks), the deployable model (posemodel: normalisation,
network, output steps), its folded batch-1 form (fastnet), checkpoints, the frame-by-frame
predictors (streaming) and the no-network one (direct). Entry point: ``checkpoint.load``."""
