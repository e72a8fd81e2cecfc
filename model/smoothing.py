"""A causal output filter, the same in live mode and in eval."""


class OutputFilter:
    """Exponential average of successive outputs [1 + future, J, 6]: y = a x + (1 - a) y.

    6D vectors average well (Gram-Schmidt re-orthonormalises them), and being causal it adds
    no look-ahead. alpha = 1 passes outputs through unchanged.
    """

    def __init__(self, alpha=1.0):
        self.alpha = float(alpha)
        self.state = None

    def reset(self):
        self.state = None

    def __call__(self, out):
        if self.alpha >= 1.0 or self.state is None:
            self.state = out.clone()
        else:
            self.state.mul_(1.0 - self.alpha).add_(out, alpha=self.alpha)
        return self.state.clone()
