"""haptics/estimation: see DESIGN.md."""
