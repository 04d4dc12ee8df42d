"""A leaderboard in the terminal: a rich table fitted to the terminal's width, and plain text for pipes.

``fitted(board, width)`` always shows the key columns (estimator, WME with its 95% CI, MAE,
coverage, pairs/s) and adds the other column groups (``board.OPTIONAL_GROUPS``: the bins,
wall pairs/s, ms/pair, input frames, bins used), most important first, each whole where it
fits in what is left; one caption line names what was left out and where to see every
column. Estimator names are never cut: the name column is as wide as the longest name, and
when even the key columns do not fit, their other cells wrap; when the name leaves no room
for them at all, each estimator gets a line of its own with its key values under it.

A board of several seeds (``--seeds``) adds, always shown, the seeds' spread of WME and MAE
and, under the table, one line per seed group with each seed's WME and MAE
(``per_seed_lines``); paired marks add the "vs next" column.

``plain(board)`` is for a pipe or a file: every column, aligned, no box drawing and no
colour, one line per row. Columns are separated by at least two spaces and no cell holds two
spaces in a row, so ``re.split(r"\\s{2,}", line)`` splits a row into its cells; scripts that
want numbers use ``--format json`` or ``csv`` (``exports``) instead.
"""

from __future__ import annotations

from rich import box
from rich.cells import cell_len
from rich.console import Group, RenderableType
from rich.padding import Padding
from rich.table import Table
from rich.text import Text

from hmbench.results.board import KEY, OPTIONAL_GROUPS, Board, Column, EmptyBins
from hmbench.results.cells import fmt_1dp, fmt_mae

#: Where every column can be seen; the command line names the run folder.
SEE_ALL = "hmbench report RUN_DIR, or --format md"
#: Gap between the columns of ``plain``.
_GAP = "  "


def fitted(board: Board, width: int, *, see_all: str = SEE_ALL) -> RenderableType:
    """The board as a rich renderable no wider than ``width`` terminal columns.

    Args:
        board: the leaderboard.
        width: the terminal's width in columns.
        see_all: where to see every column (named in the caption when some are left out).
    """
    parts: list[RenderableType] = [Text(_title(board), style="bold")]
    if board.empty_bins is not None:
        parts.append(_notice(board.empty_bins, board.dataset))
    caption: list[str] = []
    if board.rows:
        columns = choose_columns(board, width)
        widths = fit_widths(board, columns, width)
        shown = {c.group for c in columns}
        if widths is None:
            columns = [c for c in board.columns if c.group == KEY]
            parts.append(_stacked(board, columns))
        else:
            parts.append(_table(board, columns, widths))
        left_out = [c for c in board.columns if c not in columns]
        if left_out:
            caption.append(f"Left out to fit {width} columns: {_describe(left_out)}. Every column: {see_all}.")
        caption += [note.short for note in board.notes if note.group is None or note.group in shown]
        caption += per_seed_lines(board)
    else:
        caption.append("No estimator finished on this dataset.")
    caption += [f"not ranked: {u.name}: {u.job.status} — {u.reason}" for u in board.unranked]
    parts += [Text(line) for line in caption]
    return Group(*parts)


def plain(board: Board) -> str:
    """The board as plain text: title, the empty-bins notice, every column aligned, notes, unranked jobs."""
    lines = [_title(board)]
    if board.empty_bins is not None:
        lines.append(board.empty_bins.notice(board.dataset))
    if board.rows:
        table = [[c.header for c in board.columns], *([c.cell(row) for c in board.columns] for row in board.rows)]
        widths = [max(cell_len(cells[i]) for cells in table) for i in range(len(board.columns))]
        for cells in table:
            padded = [_pad(cells[0], widths[0], left=True)]
            padded += [_pad(cell, w, left=False) for cell, w in zip(cells[1:], widths[1:])]
            lines.append(_GAP.join(padded).rstrip())
        lines += [note.short for note in board.notes]
        lines += per_seed_lines(board)
    else:
        lines.append("No estimator finished on this dataset.")
    lines += [f"not ranked: {u.name}: {u.job.status} — {u.reason}" for u in board.unranked]
    return "\n".join(lines) + "\n"


def per_seed_lines(board: Board) -> list[str]:
    """The per-seed table in compact form: one line per seed group, each seed's WME (and MAE)."""
    lines: list[str] = []
    for row in board.rows:
        if row.members:
            seeds = ", ".join(f"{m.job.seed}: {fmt_1dp(m.scores.wme_deg)} ({fmt_mae(m.scores.mae_deg)})"
                              for m in row.members)
            lines.append(f"per seed, WME (MAE): {row.name}: {seeds}")
    return lines


def choose_columns(board: Board, width: int) -> list[Column]:
    """The key columns, and each optional group, most important first, that still fits whole (headers
    wrapped at spaces, cells on one line)."""
    compact = {id(c): _compact_width(board, c) for c in board.columns}
    groups = {KEY}
    for group in OPTIONAL_GROUPS:
        candidate = [c for c in board.columns if c.group in groups | {group}]
        if _table_width([compact[id(c)] for c in candidate]) <= width:
            groups.add(group)
    return [c for c in board.columns if c.group in groups]


def fit_widths(board: Board, columns: list[Column], width: int) -> list[int] | None:
    """Content widths of ``columns`` in a table at most ``width`` wide, or None when there is none.

    Cells on one line with headers wrapped at spaces, then each header unwrapped where the room
    left allows, narrowest first; when even that is too wide, the widest columns other than
    the name's are narrowed (their cells wrap at spaces), each no narrower than its longest word.
    """
    widths = [_compact_width(board, c) for c in columns]
    if _table_width(widths) <= width:
        natural = [max(w, cell_len(c.header)) for w, c in zip(widths, columns)]
        for i in sorted(range(len(widths)), key=lambda i: (natural[i] - widths[i], i)):
            if _table_width(widths) + natural[i] - widths[i] <= width:
                widths[i] = natural[i]
        return widths
    floors = [w if i == 0 else _longest_word(board, c) for i, (w, c) in enumerate(zip(widths, columns))]
    while _table_width(widths) > width:
        narrowable = [i for i in range(1, len(widths)) if widths[i] > floors[i]]
        if not narrowable:
            return None
        widest = max(narrowable, key=lambda i: (widths[i], i))
        widths[widest] -= 1
    return widths


def _table(board: Board, columns: list[Column], widths: list[int]) -> Table:
    table = Table(box=box.SIMPLE_HEAVY, show_edge=False, pad_edge=False, padding=(0, 1, 0, 0))
    for i, (column, w) in enumerate(zip(columns, widths)):
        table.add_column(Text(column.header), justify="left" if i == 0 else "right", width=w, no_wrap=i == 0,
                         overflow="fold")
    narrow = [c.narrow is not None and w < _compact_width(board, c) for c, w in zip(columns, widths)]
    for row in board.rows:
        table.add_row(*(Text(c.narrow(row) if n and c.narrow else c.cell(row)) for c, n in zip(columns, narrow)))
    return table


def _stacked(board: Board, columns: list[Column]) -> RenderableType:
    """One line per estimator with its key values under it: for names that leave no room for a table."""
    lines: list[RenderableType] = []
    for row in board.rows:
        lines.append(Text(columns[0].cell(row), style="bold"))
        lines.append(Padding(Text("; ".join(f"{c.header} {c.cell(row)}" for c in columns[1:])), (0, 0, 0, 2)))
    return Group(*lines)


def _notice(empty: EmptyBins, dataset: str) -> Text:
    return Text.assemble((f"{empty.headline}: ", "bold yellow"), empty.detail(dataset))


def _title(board: Board) -> str:
    return f"{board.dataset}: absolute error in {board.unit}, sorted by WME"


def _describe(columns: list[Column]) -> str:
    """``"the 11 bins (mean ± std per ground-truth bin), Bins used"``."""
    bins = sum(c.group == "bins" for c in columns)
    names = [f"the {bins} bins (mean ± std per ground-truth bin)"] if bins else []
    return ", ".join(names + [c.header for c in columns if c.group != "bins"])


def _compact_width(board: Board, column: Column) -> int:
    """The widest cell on one line, or the header's longest word when that is wider (the name: all of it)."""
    header = cell_len(column.header) if column is board.columns[0] else \
        max(cell_len(word) for word in column.header.split())
    return max([header, *(cell_len(column.cell(row)) for row in board.rows)])


def _longest_word(board: Board, column: Column) -> int:
    texts = [column.header, *(column.cell(row) for row in board.rows)]
    return max(cell_len(word) for text in texts for word in text.split())


def _table_width(widths: list[int]) -> int:
    """The width of ``_table``'s table: each column's content, one space of padding after each but the last,
    and one (blank) rule between columns: two spaces between columns, as in ``plain``."""
    return sum(widths) + 2 * len(widths) - 2


def _pad(text: str, width: int, *, left: bool) -> str:
    fill = " " * (width - cell_len(text))
    return text + fill if left else fill + text
