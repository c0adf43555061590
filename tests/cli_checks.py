"""A check the script tests share: bad command lines exit with one line and write nothing."""

from __future__ import annotations


def refuses(main, cases: list[tuple[list[str], str]], tmp_path) -> None:
    """Each (argv, message): ``main(argv)`` exits naming the problem and writes nothing."""
    for bad, message in cases:
        try:
            main([*bad, "--out", str(tmp_path / "bad.json")])
        except SystemExit as e:
            assert message in str(e.code)
        else:
            raise AssertionError(bad)
    assert not (tmp_path / "bad.json").exists()
