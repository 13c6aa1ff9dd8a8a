"""`transdex check`: the geometric and timing audit of a session or a dataset (docs/check.md)."""
