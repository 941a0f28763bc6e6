"""mas-rukf-env."""
