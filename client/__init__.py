"""wavediff client SDK and wire contract (pydantic + httpx only; never torch or fastapi)."""
