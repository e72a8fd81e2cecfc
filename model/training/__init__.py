"""Windows, the subject split and motion kinds (data), augmentation and mirroring, training,
evaluation, Table 1 and the inference timing. Entry point: ``train.train``."""
