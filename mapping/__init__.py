"""Maps made by driving: one lap of the boundary with the wall follower, its loop closed, a polygon out."""
