"""The study back ends' retried optimization (fejgraph.backends.lm.optimize)."""
import pytest


def test_optimize_repeats_on_qr_then_with_more_damping():
    """fejgraph.backends.lm.optimize: a refused linear system is tried again on QR, then with a larger lambda; the
    core's own settings are restored; when everything is refused the last error is raised."""
    from fejgraph.engine import LMSettings
    from fejgraph.errors import UnderconstrainedError
    from fejgraph.backends.lm import optimize

    class Core:
        def __init__(self, accept):
            self.lm, self.seen, self.accept = None, [], accept

        def optimize(self):
            self.seen.append(self.lm)
            if not self.accept(self.lm):
                raise UnderconstrainedError("refused", ())
            return "ok"

    lm = LMSettings(lambda_initial=1e-5, lambda_factor=10.0, lambda_upper_bound=1e-2)
    for accept, n in ((lambda s: True, 0), (lambda s: s.qr, 1), (lambda s: s.lambda_initial >= 1e-3, 3)):
        core = Core(accept)
        core.lm = lm
        assert optimize(core, lm) == ("ok", n) and core.lm is lm
        assert [s.qr for s in core.seen[:2]][: n + 1] == [False, True][: n + 1]
    core = Core(lambda s: False)
    core.lm = lm
    with pytest.raises(UnderconstrainedError):
        optimize(core, lm)
    assert [s.lambda_initial for s in core.seen] == pytest.approx([1e-5, 1e-5, 1e-4, 1e-3, 1e-2]) and core.lm is lm
