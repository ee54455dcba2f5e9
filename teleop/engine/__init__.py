"""teleop/engine: see DESIGN.md."""
