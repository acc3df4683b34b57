"""What a flight looks like in Foxglove: scene messages (foxglove.SceneUpdate as JSON), the
recorder that makes them from the planner's state, the live WebSocket view and its layout."""
