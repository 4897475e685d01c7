"""`tankctl audit`: a search for the disturbance that makes a controller create energy."""
