"""Per-unit acceptance reports (HTML + JSON) and the unit verdict the station writes."""
