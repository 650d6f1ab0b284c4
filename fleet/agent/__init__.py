"""What runs on (or beside) a unit: the station program, uploader, model installer and runtime detector."""
