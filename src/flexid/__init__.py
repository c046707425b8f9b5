"""flexid: neural identification of flexible-wing aircraft from flight-test data."""
