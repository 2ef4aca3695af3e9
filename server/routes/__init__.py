"""The API's routers: service (health, metrics), games, moves, pages (and the live stream)."""
