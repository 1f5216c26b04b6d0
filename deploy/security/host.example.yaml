# Security of one lab host (fleet or operator): every process on it joins the secure router as
# a client with this identity. Paths are relative to this file.
identity: agents-host                       # a name listed in the router's fleet or operators
password_file: secrets/agents-host.password # one line, chmod 600
tls:
  root_ca: certs/ca.pem                     # checks the router's certificate
  certificate: certs/agents-host.pem        # this identity's certificate (mutual TLS)
  private_key: certs/agents-host.key
  mutual: true
