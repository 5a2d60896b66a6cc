"""``results.parquet``: the run's ``results.csv`` as a Parquet table, by pyarrow.

Written once the run has ended (``flexlink cosim run --parquet``,
``flexlink.simulate(parquet=True)``), from the CSV the run streamed: the same
columns, every value a float64 read back exactly (the CSV's 17 significant digits
round-trip), so the two files hold the same numbers. pyarrow is imported only here:
a run without ``--parquet`` does not pay for its import.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["write_parquet"]


def write_parquet(csv_path: Path, parquet_path: Path) -> int:
    """Convert ``csv_path`` (a ``results.csv``) into ``parquet_path``.

    Returns
    -------
    int
        The rows written.

    Raises
    ------
    OSError
        If a file cannot be read or written.
    """
    import pyarrow as pa
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    with open(csv_path, "rb") as fh:
        header = fh.readline().decode().rstrip("\n")
    names = [name.strip('"') for name in header.split(",")]
    try:
        table = pa_csv.read_csv(
            csv_path, convert_options=pa_csv.ConvertOptions(
                column_types={name: pa.float64() for name in names}))
        pq.write_table(table, parquet_path)
    except pa.ArrowInvalid as exc:
        raise OSError(f"{csv_path} could not be converted to Parquet: {exc}") from None
    return table.num_rows
