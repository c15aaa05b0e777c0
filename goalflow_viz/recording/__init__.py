"""Rerun recordings: entity paths, the layout, one logger per stream, and batch recording to `.rrd` files."""
