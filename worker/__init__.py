"""Job workers: consume the Redis queue, run the numerical pipeline, store results (never HTTP)."""
