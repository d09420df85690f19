"""Persistence: SQLAlchemy models, the session factory and content-addressed image files."""
