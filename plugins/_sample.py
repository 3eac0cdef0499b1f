"""Where the bundled sample data lives (a few CMU takes, see ``sample_data/CREDITS.md``)."""

from pathlib import Path

#: Folder of the bundled sample: ``cmu/*.asf|amc``, ``annotations.csv``, ``CREDITS.md``.
SAMPLE_DATA = Path(__file__).resolve().parent / "sample_data"
