"""The commands that hand their arguments to another module's own parser: ``bench``, ``record-review``,
``screenshots`` and ``check``."""

from __future__ import annotations


def cmd_bench(argv: list[str]) -> int:
    from ..bench import main as bench_main

    return int(bench_main(argv) or 0)


def cmd_record_review(argv: list[str]) -> int:
    from ..review import main as review_main

    return int(review_main(argv) or 0)


def cmd_screenshots(argv: list[str]) -> int:
    from ..shots.__main__ import main as screenshots_main

    return int(screenshots_main(argv) or 0)


def cmd_check(argv: list[str]) -> int:
    from ..advisor import check_main

    return check_main(argv)
