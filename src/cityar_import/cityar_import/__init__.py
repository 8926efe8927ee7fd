"""CityGML 1.0/2.0 and terrain into a SpatiaLite city database, triangulated at import."""
