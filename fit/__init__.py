"""fit: identification of stiffness and damping groups from recorded sway."""
