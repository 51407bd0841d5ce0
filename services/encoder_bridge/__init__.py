"""encoder_bridge: wheel motion from a simulated Puzzlebot or a log onto {ns}/wheels."""
