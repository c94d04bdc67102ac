// placeholder: the page comes with the inspector UI
