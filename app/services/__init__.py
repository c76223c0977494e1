"""The server's services, one package a domain; they know no web."""
