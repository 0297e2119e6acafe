"""The fuser's REST routes, one module per concern; :mod:`services.fuser.api` assembles them."""
