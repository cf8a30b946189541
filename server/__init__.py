"""The HTTP API (FastAPI): queues jobs in Redis, serves their state and results; never imports torch."""
