"""Store calls from the event loop.

SQLite (the embedded default) is called inline, as it always was: a local file answers a short
read in well under a millisecond, less than a thread hop costs. PostgreSQL is called in the
store's own threads (server/store_pg.py: PgStore.call), each call bounded by its timeouts, so
that a database that stops answering never stalls the replica's event loop: its other requests
(/healthz, pages, static files) go on answering while those that need the database get 503.
"""

from __future__ import annotations


async def call(store, method: str, *args):
    if store.shared:
        return await store.call(method, *args)
    return getattr(store, method)(*args)
