"""What runs on (or beside) a unit: recorder/uploader, model installer, 1 kHz detector runtime."""
