"""Task distributions and data built from the MJX models and from recorded data; see DESIGN.md."""
