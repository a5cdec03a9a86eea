"""Diagnostics for commissioning: result statistics, annotated images, HTTP status and metrics.

Each part is built only when configuration switches it on; when off, nothing of
it runs on the request path (the service holds ``None`` instead of the part).
"""
