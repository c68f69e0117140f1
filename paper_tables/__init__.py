"""paper_tables package."""
