"""Entry point of ``python -m ikap_drake.training`` (see ``_cli``)."""

from ikap_drake.training._cli import main

if __name__ == "__main__":
    main()
