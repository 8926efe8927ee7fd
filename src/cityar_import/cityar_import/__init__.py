"""CityGML 1.0/2.0/3.0, CityJSON and terrain into a SpatiaLite city database, triangulated."""
