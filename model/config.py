"""The network's plain config: architectures and defaults, a dict of primitives fit for a
checkpoint. No torch here, so the CLI builds its parser without it."""

ARCHS = ("dual", "seq", "birnn")

DEFAULTS = {
    "arch": "dual", "layers": 3, "sensors": 6, "frames": 50, "features": 15,
    "joints": 22, "future": 30, "hidden": 256, "ffn": 2, "tail": 4, "basis": 10, "rnn": 512,
    "root": False,   # contact + root-velocity heads (root translation); False: pose only, as Table 1
}


def model_config(**overrides):
    """A complete config: a plain dict of primitives, fit for a checkpoint."""
    unknown = set(overrides) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown model config keys: {sorted(unknown)}")
    config = {**DEFAULTS, **overrides}
    if config["arch"] not in ARCHS:
        raise ValueError(f"arch must be one of {ARCHS}, not {config['arch']!r}")
    if config["layers"] < 1:
        raise ValueError("layers must be at least 1")
    return config
