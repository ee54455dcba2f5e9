"""teleop/record: see DESIGN.md."""
