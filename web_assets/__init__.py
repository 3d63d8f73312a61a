"""web_assets."""
