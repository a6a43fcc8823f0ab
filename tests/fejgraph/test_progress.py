"""Frame progress bars (fejgraph.progress): off by default, one bar per run when turned on."""
import os

from fejgraph import progress


def test_frames_passes_items_through_unchanged_when_off(capsys):
    items = [3, 1, 2]
    assert progress.frames(items) is items
    assert not progress.enabled()
    with progress.frame_progress(False):
        assert progress.frames(items) is items
    assert capsys.readouterr().err == ""


class FakeBar:
    """Records what fejgraph.progress asks of tqdm."""
    made: list = []

    def __init__(self, total, desc, unit, **kw):
        self.total, self.desc, self.unit, self.n, self.closed = total, desc, unit, 0, False
        FakeBar.made.append(self)

    def update(self, n):
        self.n += n

    def close(self):
        self.closed = True


def test_bar_counts_frames_with_the_run_label(monkeypatch):
    import tqdm.auto

    monkeypatch.setattr(tqdm.auto, "tqdm", FakeBar)
    FakeBar.made = []
    with progress.frame_progress(True) as on, progress.run_label("fej/keep"):
        assert on and progress.enabled()
        seen = list(progress.frames(range(7)))
        for k in progress.frames(iter(range(100)), total=100):
            if k == 4:
                break
    assert seen == list(range(7)) and not progress.enabled()
    (a, b) = FakeBar.made
    assert (a.total, a.desc, a.unit, a.n, a.closed) == (7, "fej/keep", "frame", 7, True)
    assert (b.total, b.n, b.closed) == (100, 4, True)  # a break closes the bar; 4 frames finished


def test_default_follows_whether_stderr_is_a_terminal(monkeypatch):
    import sys

    for tty in (True, False):
        monkeypatch.setattr(sys.stderr, "isatty", lambda tty=tty: tty)
        with progress.frame_progress() as on:
            assert on is tty and progress.enabled() is tty


def test_a_forked_process_shows_no_bar():
    with progress.frame_progress(True):
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # child: the setting belongs to the parent's process id
            os.write(w, b"1" if progress.enabled() else b"0")
            os._exit(0)
        os.waitpid(pid, 0)
        assert os.read(r, 1) == b"0"
