"""Windows, the subject split and motion kinds (data), augmentation and mirroring, training,
evaluation and Table 1 (the recipe of a run: recipe). Entry point: ``train.train``."""
