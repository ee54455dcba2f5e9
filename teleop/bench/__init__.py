"""teleop/bench: see DESIGN.md."""
