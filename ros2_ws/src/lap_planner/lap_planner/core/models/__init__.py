"""Component models (motor, transmission, battery) as plain numpy functions of SI quantities."""
