//! Importer for EuRoC/ASL `sensor.yaml` files (placeholder, filled in by the EuRoC work).
