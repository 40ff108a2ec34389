"""The MAHF web service: FastAPI app over the pymeshlab filter, with durable jobs."""
