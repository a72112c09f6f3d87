"""Command implementations behind ``navfuse.cli``; each module imports its heavy libraries lazily."""
