"""Other projects' farm control laws, run through their own code behind this project's
farm-controller interface (``FarmController.step``), for the control benchmark."""
