"""Library of physical effects the base half-car model lacks (filled by the effects work)."""
