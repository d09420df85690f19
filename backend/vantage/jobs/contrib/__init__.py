"""Job queues over other systems: `procrastinate` (PostgreSQL). They run the use cases' jobs, so they sit above
`vantage.services`; nothing below them imports them."""
