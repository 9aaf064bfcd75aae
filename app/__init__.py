"""embody desktop app and command line."""
