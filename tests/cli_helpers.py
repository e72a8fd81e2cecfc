"""Running the CLI in-process for the bad-input and edge tests: its exit code and its one error line."""
import hashlib
import pathlib


def cli(capsys, *argv):
    from dualpose.addon.cli import main
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def failed(capsys, code, words, *argv):
    """Run the CLI; assert the exit code and one error line containing every word."""
    rc, out, err = cli(capsys, *argv)
    lines = [ln for ln in err.splitlines() if ln.strip() and "zero length" not in ln]
    errors = [ln for ln in lines if "error:" in ln]
    assert rc == code, (rc, out[-500:], err[-1500:])
    assert "Traceback" not in err + out and len(errors) == 1, err[-1500:]
    for w in words:
        assert w.lower() in errors[0].lower(), errors[0]
    return errors[0]


def digest(path):
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()
