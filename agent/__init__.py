"""One robot: runs the law at a fixed rate and sends only its own phi^alpha."""
