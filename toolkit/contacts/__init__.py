"""The contact-level search (pure numpy geometry; never imports the simulator)."""
