from covis_lightning.cli import main

if __name__ == "__main__":
    main()
