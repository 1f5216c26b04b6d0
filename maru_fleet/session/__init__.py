"""Session core: publish goals, watch the fleet live, judge episodes, chain them into sessions."""
