"""Gather the chunk CSVs of `brace uq --chunk I/N --csv` into one CSV: the header once, the rows
by sample index (the same bytes as one `brace uq --csv` with the same seed)."""
import sys


def gather(out, parts):
    header, rows = None, []
    for p in parts:
        with open(p) as f:
            lines = f.read().splitlines()
        if header is None:
            header = lines[0]
        elif lines[0] != header:
            sys.exit(f"{p}: header differs from {parts[0]}'s")
        rows += lines[1:]
    rows.sort(key=lambda r: int(r.split(",", 1)[0]))
    with open(out, "w") as f:
        f.write("\n".join([header, *rows]) + "\n")


if __name__ == "__main__":
    gather(sys.argv[1], sys.argv[2:])
