"""Report generators (each writes under reports/)."""
