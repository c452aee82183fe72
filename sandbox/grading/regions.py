"""Exercise regions in a lesson file, and the student version that replaces them with stubs.

A region is a block of lines inside a function body:

    def allocation_matrix(arm_m, yaw_moment_per_thrust_m):
        \"\"\"Instructions for the student (kept in the student version).\"\"\"
        # BEGIN EXERCISE allocation_matrix
        ...the reference solution...
        # END EXERCISE

`student_version(text)` keeps both marker lines and replaces what lies between them by one
line, at the BEGIN marker's indentation:

        raise NotImplementedError("exercise 'allocation_matrix': ...")

so a student's file can be exported again or graded with the same markers.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

BEGIN_RE = re.compile(r"^(?P<indent>[ \t]*)# BEGIN EXERCISE (?P<name>[A-Za-z_][A-Za-z0-9_]*)[ \t]*$")
END_RE = re.compile(r"^[ \t]*# END EXERCISE[ \t]*$")
ANY_MARKER_RE = re.compile(r"#\s*(BEGIN|END)\s+EXERCISE")


class RegionError(ValueError):
    """The markers are malformed (unclosed, nested, duplicated); the message names the line."""


@dataclass(frozen=True)
class Region:
    name: str
    begin: int  # 0-based line index of the BEGIN marker
    end: int  # 0-based line index of the END marker
    indent: str

    def body(self, lines: list[str]) -> list[str]:
        return lines[self.begin + 1 : self.end]


def stub_line(name: str, indent: str) -> str:
    return (
        f"{indent}raise NotImplementedError(\"exercise '{name}': not written yet; replace this line "
        f'with your code (the instructions are above)")'
    )


def find_regions(text: str, source: str = "<lesson>") -> list[Region]:
    """Every exercise region in order; raises RegionError for malformed markers."""
    regions: list[Region] = []
    open_: tuple[str, int, str] | None = None
    for i, line in enumerate(text.splitlines()):
        begin, end = BEGIN_RE.match(line), END_RE.match(line)
        if begin:
            if open_ is not None:
                raise RegionError(
                    f"{source}:{i + 1}: BEGIN EXERCISE {begin['name']} inside exercise "
                    f"'{open_[0]}' opened on line {open_[1] + 1}; close it with # END EXERCISE first"
                )
            open_ = (begin["name"], i, begin["indent"])
        elif end:
            if open_ is None:
                raise RegionError(f"{source}:{i + 1}: # END EXERCISE without a matching # BEGIN EXERCISE")
            regions.append(Region(open_[0], open_[1], i, open_[2]))
            open_ = None
        elif ANY_MARKER_RE.search(line):
            raise RegionError(
                f"{source}:{i + 1}: malformed exercise marker {line.strip()!r}; write "
                "'# BEGIN EXERCISE name' or '# END EXERCISE' on a line of its own"
            )
    if open_ is not None:
        raise RegionError(f"{source}:{open_[1] + 1}: exercise '{open_[0]}' is never closed with # END EXERCISE")
    names = [r.name for r in regions]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise RegionError(f"{source}: exercise name(s) used twice: {', '.join(dupes)}")
    return regions


def student_version(text: str, source: str = "<lesson>") -> str:
    """The lesson with every region's body replaced by a NotImplementedError stub."""
    lines = text.splitlines()
    out: list[str] = []
    cursor = 0
    for region in find_regions(text, source):
        out += lines[cursor : region.begin + 1]
        out.append(stub_line(region.name, region.indent))
        out.append(lines[region.end])
        cursor = region.end + 1
    out += lines[cursor:]
    return "\n".join(out) + ("\n" if text.endswith("\n") else "")


__all__ = ["Region", "RegionError", "find_regions", "student_version", "stub_line"]
