"""EOL inspection station automation: one command per unit, from free motion to verdict."""
