"""One router per resource; each is mounted under /v1 by :func:`service.app.create_app` (health at the root)."""
