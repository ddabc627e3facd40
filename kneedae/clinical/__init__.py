"""Virtual clinical tests: static equilibrium, drawer (laxity) tests, the passive flexion path
(docs/clinical-tests.md)."""
