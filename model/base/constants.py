"""The project's fixed numbers, one home each. No torch here: the device parsers, the CLI's
parser and the config import it.

- ``G``: standard gravity, m/s² (specific force at rest; WitMotion and x-io report in g).
- ``RATE``: the model's frame rate, Hz. Mocap is resampled to it before Eqs. 1-3, live ticks
  run at it, and one network step is 1 / RATE s.
- ``FEATURES``: per IMU per frame: a 3x3 rotation, acceleration and angular velocity (9 + 3 + 3).
- ``WINDOW``, ``FUTURE``: the frames the network reads (the last one is the current frame) and
  the frames it predicts after it.
- ``EPS``: a length, norm or sine below which a direction is taken as undefined.
"""

G = 9.80665
RATE = 60.0
FEATURES = 15
WINDOW, FUTURE = 50, 30
EPS = 1e-6
