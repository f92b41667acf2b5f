"""Planning: road mask -> Zhang skeleton -> waypoints -> Hybrid A* (arrays in, arrays out)."""
