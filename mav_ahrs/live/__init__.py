"""The live companion-computer service: MAVLink in, attitude telemetry out."""
