"""teleop/control: see DESIGN.md."""
