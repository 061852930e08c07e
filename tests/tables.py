"""Read the plain-text metrics table (nfodd_bringup.report.format_table) back into cells."""

from typing import List


def run_cells(out: str) -> List[str]:
    """
    Return the "this run" cell of every row of the metrics table(s) in ``out``.

    A long cell wraps onto continuation lines below its row, whose metric cell is blank;
    they are joined back with one space.
    """
    cells: List[str] = []
    for ln in out.splitlines():
        parts = ln.split(" | ")
        if len(parts) != 3:
            continue
        if parts[0].strip() or not cells:
            cells.append(parts[2].strip())
        else:
            cells[-1] += " " + parts[2].strip()
    return cells
