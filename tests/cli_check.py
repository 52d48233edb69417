"""One check for the command line's bad-input contract (README: "Every subcommand prints
`jaxsus: error: ...` (one line, exit code 2)"): exit code 2, exactly one line on stderr,
starting `jaxsus: error: `, no traceback, and nothing written or changed under a folder.
"""

import os

from jaxsus.cli import main


def tree(root) -> dict:
    """Every file and folder under `root`: {relative path: (size, mtime_ns)} (folders: None)."""
    out = {}
    for d, dirs, files in os.walk(root):
        for name in dirs:
            out[os.path.relpath(os.path.join(d, name), root)] = None
        for name in files:
            st = os.stat(os.path.join(d, name))
            out[os.path.relpath(os.path.join(d, name), root)] = (st.st_size, st.st_mtime_ns)
    return out


def assert_usage_error(capsys, argv, root, match=None) -> str:
    """Run `jaxsus ARGV` in-process; assert the contract above with `root` untouched, and
    `match` (if given) in the message. Returns the error line."""
    before = tree(root)
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err, err
    assert code == 2, (code, err)
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    assert lines[0].startswith("jaxsus: error: "), err
    if match is not None:
        assert match in lines[0], err
    assert tree(root) == before, "a refused command wrote files"
    return lines[0]
