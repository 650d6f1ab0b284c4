"""The fleet service: upload intake, job queue, fine-tune workers, publication and model offers."""
